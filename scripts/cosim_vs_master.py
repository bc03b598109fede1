"""e_rms per repetition of a run's learning system under libcosim (learner FMU + plant FMU, no
reflearn code in the loop) beside the run's own iterations in our master.

    .venv/bin/reflearn run scenarios/hybrid.toml
    .venv/bin/python scripts/cosim_vs_master.py results/hybrid Hybrid [M]

M (default 1): libcosim's step is M sample times, so learner and plant exchange x_r and x every M samples
(each holds what it got in between); e_rms is then taken over those communication points. A continuous run
(run.reset = false) is compared as it ran; the host loop never resets its plant, so a run that did (the default)
differs from the second repetition on by what the stage carries over.
"""
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver

from reflearn.continuous import return_samples
from reflearn.export import system as system_export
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
        vr = {v.name.decode(): v.reference for v in ex.slave_variables(plant)}
        obs = CosimObserver.create_last_value()
        ex.add_observer(observer=obs)
        sig = RunFolder(run_dir).read_iteration(method, 1)
        n_rep = len(json.loads((run_dir / "metrics.json").read_text())["methods"][method]["iterations"])
        period = len(sig["x_d"])
        cycle = period + _gap(run_dir, sig["time"][1] - sig["time"][0])
        x = np.full(cycle * n_rep + 1, np.nan)
        x[0] = sig["x"][0]          # the plant's output at t = 0, before libcosim's first step
        for k in range(multiple, cycle * n_rep + 1, multiple):
            ex.step()
            x[k] = obs.last_real_values(plant, [vr["x"]])[0]
    seen = ~np.isnan(x[:period])    # the communication points of a repetition (every M-th sample)
    return [tracking_metrics(x[j * cycle:j * cycle + period][seen], sig["x_d"][seen])["e_rms"] for j in range(n_rep)]


def _gap(run_dir: Path, step: float) -> int:
    """Samples between repetitions: a continuous run's return move (run.return_time), else none."""
    run = json.loads((run_dir / "scenario.json").read_text())["run"]
    return 0 if run.get("reset", True) else return_samples(run.get("return_time", 0.0), step)


def main(run_dir: str, method: str, multiple: str = "1") -> None:
    root = Path(run_dir)
    master = [i["e_rms"] for i in json.loads((root / "metrics.json").read_text())["methods"][method]["iterations"]]
    cosim = cosim_e_rms(root, method, int(multiple))
    print("| repetition | " + " | ".join(str(j + 1) for j in range(len(master))) + " |")
    print("|---" * (len(master) + 1) + "|")
    print("| master e_rms [um] | " + " | ".join(f"{v:.4g}" for v in master) + " |")
    print("| libcosim e_rms [um] | " + " | ".join(f"{v:.4g}" for v in cosim) + " |")
    print("| ratio | " + " | ".join(f"{a / b:.3f}" for a, b in zip(cosim, master)) + " |")


if __name__ == "__main__":
    main(*sys.argv[1:4])
