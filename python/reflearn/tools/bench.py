"""`reflearn bench`: what a step costs, side by side in one process and run.

For the bundled plant FMU and the pass-through FMU (FMI 2.0 co-simulation, 1 input, 1
output, the same input sequence), per step: (a) a C driver compiled here that calls the
FMU's functions in a loop (the floor), (b) the master stepping the plant (C inner loop),
(b') the master's per-step Python path, (b'') the master with the plant isolated in a child
process, (d) fmpy.simulate_fmu with an input table, (e) libcosim through libcosimpy. Medians of
the repeats, with min and max, and the ratio to (a). Then the C learner FMU's doStep, and then
what a user waits for (tools/bench_jobs.py): the main job cold and warm, DNN training on two
stages, and the main job over long trajectories, where (c), the full learning iteration of the
real master, is split into its parts and set against (a).
"""
from __future__ import annotations

import contextlib
import io
import os
import platform
import resource
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from fmpy import read_model_description

from ..fmi import build as fmubuild
from ..fmi.archive import safe_extract
from ..fmi.component import FmuComponent
from ..fmi.isolation import IsolatedFmu
from ..learn.fmu_learner import write_table
from . import bench_jobs

DRIVER_SOURCE = Path(__file__).parents[1] / "fmi" / "c" / "driver.c"
TIMER_SOURCE = Path(__file__).parents[1] / "fmi" / "c" / "step_timer.c"


def machine() -> dict:
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "system": platform.platform()}


def _stats(seconds: list[float], steps: int) -> dict:
    us = [s / steps * 1e6 for s in seconds]
    return {"median_us": statistics.median(us), "min_us": min(us), "max_us": max(us), "repeats": len(us)}


def _timed(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _compile(tmp: Path, source: Path, name: str) -> Path:
    exe = tmp / name
    cmd = ["gcc", "-O2", "-std=c99", "-D_DEFAULT_SOURCE", f"-I{fmubuild.FMI_HEADERS}",
           f"-I{source.parent}", str(source), "-o", str(exe), "-ldl", "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return exe


def bench_fmu(fmu: Path, steps: int, repeat: int, tmp: Path, driver: Path, log) -> dict:
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    h = 1e-4
    t = np.arange(steps) * h
    x_r = 30 + 20 * np.sin(2 * np.pi * 5 * t)
    rows = {}
    unz = tmp / fmu.stem
    safe_extract(fmu, unz)
    lib = unz / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    log(f"  {fmu.name}: (a) C driver")
    out = subprocess.run([str(driver), str(lib), md.guid, str(steps), str(repeat), repr(h), str(vr["x_r"]),
                          str(vr["x"])], check=True, capture_output=True, text=True).stdout
    rows["a_c_driver"] = _stats([float(v) for v in out.split()], steps)
    comp = FmuComponent(fmu, inputs=("x_r",), outputs=("x",))
    comp.simulate({"x_r": x_r[:100]})
    log(f"  {fmu.name}: (b) master, plant alone")
    fast = {}
    rows["b_master_plant"] = _stats(_timed(lambda: fast.update(comp.simulate({"x_r": x_r})), repeat), steps)
    slow_comp = FmuComponent(fmu, inputs=("x_r",), outputs=("x",), per_step=True)
    slow = {}
    log(f"  {fmu.name}: (b') master, per-step Python path")
    rows["b_master_per_step_python"] = _stats(_timed(lambda: slow.update(slow_comp.simulate({"x_r": x_r})),
                                                     max(1, repeat // 2)), steps)
    log(f"  {fmu.name}: (b'') master, plant isolated in a child process")
    iso = IsolatedFmu(fmu, inputs=("x_r",), outputs=("x",))
    iso.simulate({"x_r": x_r[:100]})            # start the child outside the timing
    isolated = {}
    rows["b_master_plant_isolated"] = _stats(_timed(lambda: isolated.update(iso.simulate({"x_r": x_r})), repeat),
                                             steps)
    iso.close()
    agree = bool(np.array_equal(fast["x"], slow["x"]) and np.array_equal(fast["x"], isolated["x"]))
    rows.update(_bench_other_hosts(fmu, t, x_r, repeat, steps, log))
    floor = rows["a_c_driver"]["median_us"]
    for r in rows.values():
        if "median_us" in r:
            r["ratio_to_a"] = r["median_us"] / floor
    comp.close()
    slow_comp.close()
    return {"loops": rows, "fast_and_per_step_paths_agree": agree}


def _bench_other_hosts(fmu: Path, t, x_r, repeat: int, steps: int, log) -> dict:
    """(d) fmpy.simulate_fmu and (e) libcosim on the same input."""
    from fmpy import simulate_fmu
    rows = {}
    h = float(t[1] - t[0])
    log(f"  {fmu.name}: (d) fmpy.simulate_fmu")
    table = np.array(list(zip(t, x_r)), dtype=[("time", float), ("x_r", float)])
    def fmpy_run():   # fmpy prints "missing input" warnings for the unconnected inputs: keep stdout clean
        with contextlib.redirect_stdout(io.StringIO()):
            simulate_fmu(str(fmu), stop_time=t[-1], step_size=h, output_interval=h, input=table, output=["x"])
    rows["d_fmpy_simulate_fmu"] = _stats(_timed(fmpy_run, max(1, repeat // 2)), steps)
    log(f"  {fmu.name}: (e) libcosim")
    try:
        from ..fmi.libcosim import run_libcosim      # deferred: libcosimpy is an optional (test) dependency
        n_e = min(steps, 20000)       # libcosim is slow: fewer steps, same per-step figure
        rows["e_libcosim"] = _stats(_timed(lambda: run_libcosim(fmu, {"x_r": x_r[:n_e]}, ["x"], h), 1), n_e)
    except ImportError as e:
        rows["e_libcosim"] = {"error": str(e)}
    return rows


def bench_learner_fmu(samples: int, repetitions: int, gaps, tmp: Path, log) -> dict:
    """The C learner FMU's doStep, timed one by one in C (fmi/c/step_timer.c) over `repetitions`
    repetitions of a task of `samples` samples (a 5 Hz sine over the stroke), for each gap: the median step, the worst
    step inside a repetition, and the worst step of a whole repetition with its boundary (the
    update: in the step after the last sample with gap = 0, spread over the gap otherwise)."""
    fmu = fmubuild.fmu_path("ReferenceLearner", 2)
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ts = 1e-4
    t = np.arange(samples) * ts
    x_d = 30 + 20 * np.sin(2 * np.pi * 5 * t)
    unz = tmp / "learner"
    safe_extract(fmu, unz)
    (unz / "resources").mkdir(exist_ok=True)
    write_table(unz / "resources" / "x_d.csv", t, x_d, "x_d")
    exe = _compile(tmp, TIMER_SOURCE, "step_timer")
    lib = unz / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    out = {"samples": len(t), "repetitions": repetitions, "gaps": {}}
    for gap in gaps:
        log(f"  ReferenceLearner: {repetitions} repetitions of {len(t)} samples, gap {gap}")
        args = [str(exe), str(lib), md.guid, (unz / "resources").as_uri(), str(len(t)), str(repetitions), str(gap),
                *(str(vr[n]) for n in ("Ts", "period", "gap", "x", "x_r")), repr(ts)]
        ns = np.array(subprocess.run(args, check=True, capture_output=True, text=True).stdout.split(), float)
        cycle = ns.reshape(repetitions, len(t) + gap) / 1e3           # us, one row per repetition
        inside = cycle[:, :len(t) - 1]                                 # before the step recording the last sample
        boundary = cycle[:, len(t) - 1:]                               # that step and the gap: the update's steps
        out["gaps"][str(gap)] = {"median_us": float(np.median(cycle)), "p99_us": float(np.percentile(cycle, 99)),
                                 "worst_inside_us": float(inside.max()), "worst_boundary_us": float(boundary.max()),
                                 "worst_with_boundary_us": float(cycle.max())}
    return out


def run_bench(steps: int = 100_000, repeat: int = 5, learner_samples: int = 20_000, long_durations=(2.0, 10.0, 60.0),
              job_sets=(), log=print, long_periods=(100, 1000)) -> dict:
    fmubuild.build_all(log=lambda *_: None)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        driver = _compile(tmp, DRIVER_SOURCE, "driver")
        result = {"machine": machine(), "steps": steps, "repeat": repeat, "fmus": {}}
        for name in ("PiezoStage", "Passthrough"):
            log(f"bench: {name}")
            result["fmus"][name] = bench_fmu(fmubuild.fmu_path(name, 2), steps, repeat, tmp, driver, log)
        log("bench: the C learner FMU")
        result["learner_fmu"] = bench_learner_fmu(learner_samples, 5, (0, 100), tmp, log)
        log("bench: what a user waits for (each a `reflearn run` in a child process)")
        floor = result["fmus"]["PiezoStage"]["loops"]["a_c_driver"]["median_us"]
        result["jobs"] = {"main_job": bench_jobs.main_job(tmp, job_sets, log),
                          "training": bench_jobs.training(tmp, job_sets, log),
                          "long_trajectories": bench_jobs.long_trajectories(tmp, long_durations, floor, job_sets, log),
                          "continuous_scan": bench_jobs.continuous_scan(tmp, long_periods, job_sets, log)}
    result["peak_memory_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return result


def format_bench(r: dict) -> str:
    m = r["machine"]
    lines = [f"reflearn bench on {m['cpu']} ({m['cores']} cores), {r['steps']} steps, {r['repeat']} repeats", ""]
    for name, fr in r["fmus"].items():
        lines += [f"{name} (FMI 2.0 CS)", "| loop | median us/step | min | max | x (a) |", "|---|---|---|---|---|"]
        for loop, s in fr["loops"].items():
            if "median_us" in s:
                lines.append(f"| {loop} | {s['median_us']:.3f} | {s['min_us']:.3f} | {s['max_us']:.3f} | "
                             f"{s['ratio_to_a']:.2f} |")
            else:
                lines.append(f"| {loop} | {s.get('error')} | | | |")
        lines += [f"fast and per-step paths agree: {fr['fast_and_per_step_paths_agree']}", ""]
    lf = r["learner_fmu"]
    lines += [f"Learner FMU (ReferenceLearner, FMI 2.0, RBFNN), {lf['repetitions']} repetitions of {lf['samples']} "
              "samples, one doStep timed in C", "| gap | median us/step | p99 | worst inside a repetition | "
              "worst update step (the boundary and the gap) |", "|---|---|---|---|---|"]
    for gap, g in lf["gaps"].items():
        lines.append(f"| {gap} | {g['median_us']:.3f} | {g['p99_us']:.3f} | {g['worst_inside_us']:.1f} | "
                     f"{g['worst_boundary_us']:.1f} |")
    lines.append("")
    lines += bench_jobs.format_jobs(r["jobs"])
    lines.append(f"Peak memory (whole bench process): {r['peak_memory_mib']:.0f} MiB")
    return "\n".join(lines)
