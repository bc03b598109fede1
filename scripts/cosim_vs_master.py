"""e_rms per repetition of a run's learning system under libcosim (learner FMU + plant FMU, no
reflearn code in the loop) beside the run's own iterations in our master; with --omsimulator, under
OMSimulator's command line as well (the exported learning.ssp, and replay.ssp: the best iteration replayed).

    .venv/bin/reflearn run scenarios/hybrid.toml
    .venv/bin/python scripts/cosim_vs_master.py results/hybrid Hybrid [M] [--omsimulator PATH]

M (default 1): libcosim's step is M sample times, so learner and plant exchange x_r and x every M samples
(each holds what it got in between); e_rms is then taken over those communication points. A continuous run
(run.reset = false) is compared as it ran; the host loop never resets its plant, so a run that did (the default)
differs from the second repetition on by what the stage carries over. PATH: an OMSimulator executable (built
from source: docs/other-hosts.md); it runs each SSP at the step its annotations give, with --stopTime its
DefaultExperiment's (OMSimulator's command line does not read that one).
"""
import argparse
import csv
import json
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver

from reflearn.export import system as system_export
from reflearn.export.reference import load_reference
from reflearn.metrics import tracking_metrics
from reflearn.results import RunFolder


def cosim_e_rms(run_dir: Path, method: str, multiple: int = 1) -> list[float]:
    log_output_level(CosimLogLevel.ERROR)
    with tempfile.TemporaryDirectory() as tmp:
        xml = system_export.export_learning_system(run_dir, "osp", Path(tmp) / "loop", method=method)
        if multiple != 1:      # the OSP's base step, M sample times
            text = xml.read_text()
            start = text.index("<BaseStepSize>") + len("<BaseStepSize>")
            end = text.index("</BaseStepSize>")
            xml.write_text(text[:start] + repr(float(text[start:end]) * multiple) + text[end:])
        ex = CosimExecution.from_osp_config_file(str(xml.parent))
        plant = ex.slave_index_from_instance_name("plant")
        name, scale = _measured(run_dir, method)
        vr = {v.name.decode(): v.reference for v in ex.slave_variables(plant)}
        obs = CosimObserver.create_last_value()
        ex.add_observer(observer=obs)
        sig = RunFolder(run_dir).read_iteration(method, 1)
        n_rep = len(json.loads((run_dir / "metrics.json").read_text())["methods"][method]["iterations"])
        period = len(sig["x_d"])
        cycle = period + (_gap(run_dir) or 0)
        x = np.full(cycle * n_rep + 1, np.nan)
        x[0] = sig["x"][0]          # the plant's output at t = 0, before libcosim's first step
        for k in range(multiple, cycle * n_rep + 1, multiple):
            ex.step()
            x[k] = obs.last_real_values(plant, [vr[name]])[0] / scale
    return _per_repetition(x, sig["x_d"], cycle, n_rep)


def _per_repetition(x: np.ndarray, x_d: np.ndarray, cycle: int, n_rep: int) -> list[float]:
    """e_rms of each repetition of x (samples of a host loop from t = 0, a repetition every `cycle`; NaN where
    there was no communication point)."""
    period = len(x_d)
    seen = ~np.isnan(x[:period])    # the communication points of a repetition (every M-th sample)
    return [tracking_metrics(x[j * cycle:j * cycle + period][seen], x_d[seen])["e_rms"] for j in range(n_rep)]


def omsimulator_run(exe: str, ssp: Path, column: str, n: int) -> np.ndarray:
    """`exe SSP --stopTime=T --resultFile=...` (T: the SSP's DefaultExperiment's), and `column` of its result at
    the first n sample points (the last row of each time: the value once the step to it is done)."""
    with zipfile.ZipFile(ssp) as z:
        exp = ET.fromstring(z.read("SystemStructure.ssd")).find(f"{{{system_export.NS['ssd']}}}DefaultExperiment")
    result = ssp.with_name(ssp.stem + "_res.csv")
    try:
        proc = subprocess.run([exe, ssp.name, f"--stopTime={exp.get('stopTime')}", f"--resultFile={result.name}"],
                              cwd=ssp.parent, capture_output=True, text=True, timeout=3600)
    except (OSError, subprocess.TimeoutExpired) as e:
        sys.exit(f"{exe} {ssp.name}: {e}")
    if proc.returncode != 0 or not result.exists():
        sys.exit(f"{exe} {ssp.name}: exit status {proc.returncode}\n{proc.stdout[-3000:]}{proc.stderr[-3000:]}")
    with open(result, newline="") as f:
        rows = csv.reader(f)
        names = [h.strip() for h in next(rows)]
        col = next((i for i, h in enumerate(names) if h.endswith("." + column)), None)
        if col is None:
            sys.exit(f"{result}: no column *.{column} (columns: {', '.join(names)})")
        last = {round(float(r[0]), 12): float(r[col]) for r in rows}
    if len(last) < n:
        sys.exit(f"{result}: {len(last)} time points, expected {n} (did {exe} stop early?)")
    return np.array([last[t] for t in sorted(last)][:n])


def omsimulator_e_rms(run_dir: Path, method: str, exe: str) -> tuple[list[float], list[float]]:
    """The run's learning.ssp in OMSimulator and its replay.ssp (the kept iteration replayed: once, or from a run
    never reset again and again with the return move between), e_rms per repetition of each."""
    sig = RunFolder(run_dir).read_iteration(method, 1)
    n_rep = len(json.loads((run_dir / "metrics.json").read_text())["methods"][method]["iterations"])
    gap = _gap(run_dir)
    cycle = len(sig["x_d"]) + (gap or 0)
    with tempfile.TemporaryDirectory() as tmp:
        learning = system_export.export_learning_system(run_dir, "ssp", Path(tmp) / "learning.ssp", method=method)
        name, scale = _measured(run_dir, method)
        x = omsimulator_run(exe, learning, "plant." + name, cycle * n_rep) / scale
        learnt = _per_repetition(x, sig["x_d"], cycle, n_rep)
        replay = system_export.export_system(run_dir, "ssp", Path(tmp) / "replay.ssp", method=method)
        n_play = 1 if gap is None else n_rep
        x = omsimulator_run(exe, replay, "plant." + name, cycle * n_play) / scale
    return learnt, _per_repetition(x, sig["x_d"], cycle, n_play)


def _measured(run_dir: Path, method: str) -> tuple[str, float]:
    """The plant FMU's variable for x, and its scale (the FMU's value = our um x scale)."""
    wiring = system_export.plant_wiring(load_reference(run_dir, None, method))
    return wiring.outputs[0][0], wiring.x_scale


def _gap(run_dir: Path) -> int | None:
    """Samples between repetitions: a continuous run's return move (run.return_time); None for a run that resets."""
    return load_reference(run_dir, 1).gap


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("method")
    p.add_argument("multiple", nargs="?", type=int, default=1, help="libcosim's step in sample times")
    p.add_argument("--omsimulator", metavar="PATH", help="also run the exported SSPs in this OMSimulator")
    a = p.parse_args(argv)
    entry = json.loads((a.run_dir / "metrics.json").read_text())["methods"][a.method]
    master = [i["e_rms"] for i in entry["iterations"]]
    rows = [("master e_rms [um]", master), ("libcosim e_rms [um]", cosim_e_rms(a.run_dir, a.method, a.multiple))]
    if a.omsimulator:
        learnt, replayed = omsimulator_e_rms(a.run_dir, a.method, a.omsimulator)
        rows.append(("OMSimulator e_rms [um]", learnt))
    print("| repetition | " + " | ".join(str(j + 1) for j in range(len(master))) + " |")
    print("|---" * (len(master) + 1) + "|")
    for name, values in rows:
        print(f"| {name} | " + " | ".join(f"{v:.4g}" for v in values) + " |")
    for name, values in rows[1:]:
        print(f"| {name.split()[0]} / master | " + " | ".join(f"{a / b:.3f}" for a, b in zip(values, master)) + " |")
    if a.omsimulator:
        j = entry["final_iteration"]
        played = ("replayed from rest" if len(replayed) == 1 else
                  f"played {len(replayed)} times from rest, never reset, the run's return move between")
        print(f"\nreplay.ssp in OMSimulator (iteration {j} {played}): e_rms "
              f"{', '.join(f'{v:.4g}' for v in replayed)} um; the master's iteration {j}: {master[j - 1]:.4g} um")


if __name__ == "__main__":
    main()
