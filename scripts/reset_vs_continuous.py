"""e_rms per repetition with and without a reset before each one: a continuous scenario (default
scenarios/continuous.toml) as it is (a stage never reset) and in the paper's protocol (run.reset = true), on the
bundled PiezoStage and on the VendorStage variant (the same stage in metres, other names,
canGetAndSetFMUstate = false). Prints the tables of docs/continuous.md.

    .venv/bin/python scripts/reset_vs_continuous.py [SCENARIO [OUT_DIR]]   (default OUT_DIR results/reset_vs_continuous)
"""
import json
import sys
from pathlib import Path

from reflearn import scenario
from reflearn.master import run_scenario

SCENARIO = str(Path(__file__).resolve().parents[1] / "scenarios" / "continuous.toml")
STAGES = {"PiezoStage": [],
          "VendorStage": ['plant.fmu="bundled:VendorStage"',
                          'plant.map={x_r="setpoint", x="position", u_ff="voltage_offset", x_true="position_true"}']}
MODES = {"reset": ["run.reset=true", "run.return_time=0"], "continuous": []}
SHOWN = (1, 2, 3, 5, 10)


def run(path: str, out: Path, stage: str, mode: str) -> dict:
    sets = STAGES[stage] + MODES[mode] + [f'run.out="{out / f"{Path(path).stem}_{stage}_{mode}"}"']
    root = run_scenario(scenario.load(path, sets), quiet=True, force=True)
    methods = json.loads((root / "metrics.json").read_text())["methods"]
    return {name: [i["e_rms"] for i in m["iterations"]] for name, m in methods.items()}


def main(path: str = SCENARIO, out: str = "results/reset_vs_continuous") -> None:
    out = Path(out)
    print("e_rms [nm] per repetition\n")
    print("| stage | method | protocol | " + " | ".join(f"rep. {j}" for j in SHOWN) + " | continuous / reset at those |")
    print("|---" * (len(SHOWN) + 4) + "|")
    for stage in STAGES:
        e = {mode: run(path, out, stage, mode) for mode in MODES}
        for name in e["reset"]:
            for mode in MODES:
                vals = e[mode][name]
                cells = [f"{vals[j - 1] * 1000:.4g}" if j <= len(vals) else "" for j in SHOWN]
                ratio = " / ".join(f"{e['continuous'][name][j - 1] / e['reset'][name][j - 1]:.2f}" for j in SHOWN
                                   if j <= len(vals)) if mode == "continuous" else ""
                print(f"| {stage} | {name} | {mode} | " + " | ".join(cells) + f" | {ratio} |", flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:3])
