"""`reflearn bench`'s second half: what a user waits for, each job a `reflearn run` in a child
process, timed by the wall clock, with the child's own peak resident memory (wait4).

- the main job (scenarios/hybrid.toml) cold, in an empty folder (it trains its DNN first), and
  warm (the model cached: torch is never imported);
- DNN training on the bundled stage at 10 kHz (the paper's NURBS family, and the tasks family, whose row's
  Forward-DNN is the NURBS one trained again in its own folder) and on the VendorStage (metres) at 20 kHz
  (scenarios/offline_table3.toml: the inverse and the Forward-DNN): seconds, epochs, and the
  Offline-DNN's and Forward-DNN's e_rms / e_max on the test trajectory;
- the main job over long trajectories (10 iterations each, .npz signals, model cached): time per
  sample of the learning iterations, split into the parts of an iteration, and peak memory;
- a scan learnt per period on a stage never reset (scenarios/long_scan.toml) over 100 and 1000 periods side by
  side: peak memory, seconds per period at the start and at the end, and the error level at the end.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from ..dnn.generator import read_meta
from ..results import RunMetrics, read_metrics

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"
VENDOR_20KHZ = ['plant.fmu="bundled:VendorStage"', "plant.step=5e-5",
                'plant.map={x_r="setpoint", x="position", u_ff="voltage_offset", d="disturbance", '
                'x_true="position_true", u="drive_voltage"}']


def run_child(scenario: str, out: str, cwd: Path, sets=()) -> dict:
    """`reflearn run SCENARIO --out OUT` in `cwd`: wall seconds, the child's peak RSS [MiB], its metrics."""
    cwd.mkdir(parents=True, exist_ok=True)
    args = [sys.executable, "-m", "reflearn.cli", "run", str(SCENARIOS / scenario), "--quiet", "--out", out]
    for s in sets:
        args += ["--set", s]
    log = cwd / f"{out}.log"
    t0 = time.perf_counter()
    with open(log, "w") as err:
        proc = subprocess.Popen(args, cwd=cwd, stdout=subprocess.DEVNULL, stderr=err)
        try:        # wait4: the peak RSS of this child (and of the children it reaped), not of earlier jobs
            _, status, usage = os.wait4(proc.pid, 0)
        except BaseException:       # interrupted: the job does not outlive the bench
            proc.kill()
            proc.wait()
            raise
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"bench: {' '.join(args[3:])} exited {proc.returncode}: {log.read_text()[-1500:]}")
    return {"wall_seconds": wall, "peak_memory_mib": usage.ru_maxrss / 1024, "metrics": read_metrics(cwd / out)}


def _model_row(metrics: RunMetrics, method: str) -> dict:
    entry = metrics.methods[method]
    meta = read_meta(entry.model)
    return {"training_seconds": meta["seconds"]["train"], "data_seconds": meta["seconds"]["collect"],
            "epochs": meta["epochs_run"], "device": meta["device"], "e_rms": entry.kept().e_rms,
            "e_max": entry.kept().e_max}


def main_job(tmp: Path, sets=(), log=print) -> dict:
    """The README's main job cold (empty folder: the DNN is trained) and then warm (cached)."""
    out = {}
    for kind in ("cold", "warm"):
        log(f"  main job ({kind})")
        r = run_child("hybrid.toml", kind, tmp / "main_job", sets)
        out[kind] = {"wall_seconds": r["wall_seconds"], "peak_memory_mib": r["peak_memory_mib"],
                     "hybrid_e_rms": r["metrics"].methods["Hybrid"].kept().e_rms}
    out["training"] = _model_row(r["metrics"], "Hybrid")
    return out


def training(tmp: Path, sets=(), log=print) -> dict:
    """Both DNNs trained from scratch on each stage, and what they give on the test trajectory."""
    out = {}
    for label, stage_sets in (("PiezoStage_10kHz", []), ("VendorStage_20kHz", VENDOR_20KHZ),
                              ("PiezoStage_10kHz_tasks_family", ['dnn.family="tasks"'])):
        log(f"  DNN training: {label}")
        r = run_child("offline_table3.toml", "run", tmp / f"train_{label}", [*stage_sets, 'run.signals="npz"', *sets])
        m = r["metrics"]
        out[label] = {"samples": m.samples, "step": m.step, "wall_seconds": r["wall_seconds"],
                      "peak_memory_mib": r["peak_memory_mib"], "PID_e_rms": m.methods["PID"].kept().e_rms,
                      "offline_dnn": _model_row(m, "Offline-DNN"), "forward_dnn": _model_row(m, "Forward-DNN")}
    return out


def long_trajectories(tmp: Path, durations, floor_us: float, sets=(), log=print) -> dict:
    """The main job over each duration (model cached by main_job in the same folder); its Hybrid
    iterations per sample, split into their parts, and as a multiple of the C driver's step (a)."""
    out = {}
    for d in durations:
        log(f"  long trajectory: {d:g} s")
        r = run_child("hybrid.toml", f"long_{d:g}", tmp / "main_job",
                      [*sets, f"trajectory.duration={d}", 'run.signals="npz"'])
        entry = r["metrics"].methods["Hybrid"]
        n = r["metrics"].samples * len(entry.iterations)
        per_sample = sum(entry.iteration_seconds) / n * 1e6
        out[f"{d:g}"] = {"samples": r["metrics"].samples, "iterations": len(entry.iterations),
                         "wall_seconds": r["wall_seconds"], "peak_memory_mib": r["peak_memory_mib"],
                         "iteration_us_per_sample": per_sample, "iteration_ratio_to_a": per_sample / floor_us,
                         "parts_us_per_sample": {k: sum(v) / n * 1e6 for k, v in entry.iteration_parts.items()}}
    return out


def continuous_scan(tmp: Path, counts, sets=(), log=print) -> dict:
    """scenarios/long_scan.toml over each count of periods: wall seconds, peak memory, the median seconds per period
    over its first and last tenth, and the median e_rms over its second and last tenth (the noise floor beside)."""
    out = {}
    for n in counts:
        log(f"  continuous scan: {n} periods")
        r = run_child("long_scan.toml", f"scan_{n}", tmp / "continuous", [*sets, f"run.iterations={n}"])
        entry = r["metrics"].methods["Combined"]
        secs, e = entry.iteration_seconds or [], [it.e_rms for it in entry.iterations]
        if len(e) < 2:
            raise RuntimeError(f"bench: scenarios/long_scan.toml over {n} periods: {entry.status} after {len(e)} "
                               f"({entry.message})")
        tenth = max(1, len(e) // 10)
        out[str(n)] = {"periods": len(e), "status": entry.status, "wall_seconds": r["wall_seconds"],
                       "peak_memory_mib": r["peak_memory_mib"], "noise_floor_rms": r["metrics"].noise_floor_rms,
                       "seconds_per_period_first": statistics.median(secs[:tenth]),
                       "seconds_per_period_last": statistics.median(secs[-tenth:]),
                       "e_rms_second_tenth": statistics.median(e[tenth:2 * tenth] or e),
                       "e_rms_last_tenth": statistics.median(e[-tenth:])}
    return out


def format_jobs(jobs: dict) -> list[str]:
    """The jobs' figures as the markdown lines of `reflearn bench`."""
    mj = jobs["main_job"]
    lines = ["Main job (scenarios/hybrid.toml), each a child process:", "| run | wall s | peak MiB | Hybrid e_rms um |",
             "|---|---|---|---|"]
    for kind in ("cold", "warm"):
        lines.append(f"| {kind} | {mj[kind]['wall_seconds']:.2f} | {mj[kind]['peak_memory_mib']:.0f} | "
                     f"{mj[kind]['hybrid_e_rms']:.4g} |")
    lines += ["", "DNN training (scenarios/offline_table3.toml, from scratch):",
              "| stage | test samples | model | train s | epochs | data s | e_rms um | e_max um |", "|---|---|---|---|---|---|---|---|"]
    for stage, t in jobs["training"].items():
        for label, key in (("Offline-DNN", "offline_dnn"), ("Forward-DNN", "forward_dnn")):
            m = t[key]
            lines.append(f"| {stage} | {t['samples']} | {label} | {m['training_seconds']:.2f} | {m['epochs']} | "
                         f"{m['data_seconds']:.2f} | {m['e_rms']:.5g} | {m['e_max']:.4g} |")
    lines += ["", "Main job over long trajectories (Hybrid iterations, .npz signals, model cached):"]
    parts = sorted({k for r in jobs["long_trajectories"].values() for k in r["parts_us_per_sample"]})
    lines += ["| trajectory s | samples | wall s | peak MiB | iteration us/sample | x (a) | " +
              " | ".join(parts) + " |", "|---" * (6 + len(parts)) + "|"]
    for d, r in jobs["long_trajectories"].items():
        lines.append(f"| {d} | {r['samples']} | {r['wall_seconds']:.2f} | {r['peak_memory_mib']:.0f} | "
                     f"{r['iteration_us_per_sample']:.3f} | {r['iteration_ratio_to_a']:.2f} | " +
                     " | ".join(f"{r['parts_us_per_sample'].get(k, 0):.3f}" for k in parts) + " |")
    if "continuous_scan" not in jobs:       # a bench JSON written before the job existed
        return lines + [""]
    lines += ["", "A scan learnt per period, never reset (scenarios/long_scan.toml: 10 Hz triangle, 1000 samples a period):",
              "| periods | status | wall s | peak MiB | s/period, first tenth | s/period, last tenth | "
              "e_rms um, second tenth | e_rms um, last tenth | noise floor um |", "|---" * 9 + "|"]
    for n, r in jobs["continuous_scan"].items():
        lines.append(f"| {n} | {r['status']} | {r['wall_seconds']:.1f} | {r['peak_memory_mib']:.0f} | "
                     f"{r['seconds_per_period_first']:.4f} | {r['seconds_per_period_last']:.4f} | "
                     f"{r['e_rms_second_tenth']:.4g} | {r['e_rms_last_tenth']:.4g} | {r['noise_floor_rms']:.4g} |")
    return lines + [""]
