"""Cyclic trials on the simulated stage: scenarios/trial_periodic.toml (a 100 Hz rounded triangle, 20-40 um, five
periods a table, norm-optimal ILC) played by `reflearn trial run --device fmu:bundled:PiezoStage` (never reset),
each trial's table 1 + K times back to back, the learner learning from the mean of the last K, K = 1, 2, 8, 32,
10 trials each. Prints, per K: the first trial whose last cycle is within twice the stage's 2 nm noise floor,
one cycle's e_rms (e_rms_cycle) at trials 3, 5, 10, the mean's at trial 10, and the noise left in the mean (the
cycles' spread over sqrt(K)). The table of docs/real-stage.md.

    .venv/bin/python scripts/cyclic_trials.py [OUT_DIR]      (default results/cyclic_trials)
"""
import json
import sys
from pathlib import Path

from reflearn.cli import main as reflearn

ROOT = Path(__file__).resolve().parents[1]
COUNTS = (1, 2, 8, 32)
FLOOR = 0.002          # [um] the bundled PiezoStage's sensor noise


def main(out: str = "results/cyclic_trials") -> None:
    if not (ROOT / "models" / "ident-nominal" / "x_r.npz").exists():      # the scenario's learner_options.model
        assert reflearn(["identify", str(ROOT / "scenarios" / "identify.toml"), "--no-plot"]) == 0
    print("| cycles averaged | first trial within 2x the floor | e_rms_cycle [nm], trials 3 / 5 / 10 "
          "| e_rms of the mean [nm], trial 10 | noise left in the mean [nm] |\n|---|---|---|---|---|")
    for k in COUNTS:
        folder = Path(out) / f"cycles_{k}"
        if not (folder / "metrics.json").exists():
            assert reflearn(["trial", "run", str(ROOT / "scenarios" / "trial_periodic.toml"), "--out", str(folder),
                             "--device", "fmu:bundled:PiezoStage", "--set", f"trial.cycles={k}", "--trials", "10"]) == 0
        entry = json.loads((folder / "metrics.json").read_text())["methods"]["NO-ILC"]
        cycle = [it.get("e_rms_cycle", it["e_rms"]) for it in entry["iterations"]]
        reached = next((j + 1 for j, v in enumerate(cycle) if v < 2 * FLOOR), None)
        noise = entry["trials"][-1].get("cycles", {}).get("noise_in_mean_um")
        print(f"| {k} | {reached or '-'} | {' / '.join(f'{cycle[j - 1] * 1e3:.3g}' for j in (3, 5, 10))} | "
              f"{entry['iterations'][-1]['e_rms'] * 1e3:.3g} | {'-' if noise is None else f'{noise * 1e3:.3g}'} |",
              flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:2])
