"""Learning a steady scan from the mean of several cycles (run.cycles): a 100 Hz rounded triangle (0-20 um), one
period a cycle, never reset, the combined method (linear inverse, then norm-optimal ILC) learning from the mean of
K cycles per iteration, K = 1, 4, 8 (40, 20 and 12 iterations). Prints, per K: the periods played until one
cycle's e_rms is below twice the noise floor, and the last three iterations' e_rms of one cycle (e_rms_cycle),
of the noise-free position (e_rms_true) and of the mean the learner saw (e_rms). The table of docs/continuous.md.

    .venv/bin/python scripts/averaging_cycles.py [OUT_DIR]      (default results/averaging_cycles)
"""
import json
import sys
import tempfile
from pathlib import Path

from reflearn import scenario
from reflearn.master import run_scenario

SCENARIO = """
[run]
name = "averaging_cycles"
iterations = {iterations}
reset = false
cycles = {cycles}
out = "{out}"
[plant]
fmu = "bundled:PiezoStage"
[trajectory]
kind = "triangle"
wave = {{ frequency = 100.0, amplitude = 10.0, periods = 1, steady = true }}
[[method]]
name = "Combined"
generator = "linear_inverse"
learner = "ilc_norm_optimal"
"""
RUNS = ((1, 40), (4, 20), (8, 12))


def main(out: str = "results/averaging_cycles") -> None:
    print("| cycles averaged | periods to 2x the floor | e_rms_cycle [nm], last 3 | e_rms_true [nm], last 3 "
          "| e_rms of the mean [nm], last 3 |\n|---|---|---|---|---|")
    for cycles, iterations in RUNS:
        root = Path(out).resolve() / f"cycles_{cycles}"
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "s.toml"
            path.write_text(SCENARIO.format(iterations=iterations, cycles=cycles, out=root))
            run_scenario(scenario.load(path), quiet=True, force=True)
        m = json.loads((root / "metrics.json").read_text())
        rows, floor = m["methods"]["Combined"]["iterations"], m["noise_floor_rms"]
        cycle = [r.get("e_rms_cycle", r["e_rms"]) for r in rows]
        reached = next((j + 1 for j, v in enumerate(cycle) if v < 2 * floor), None)
        last = lambda vals: ", ".join(f"{v * 1000:.3g}" for v in vals[-3:])
        print(f"| {cycles} | {'-' if reached is None else reached * cycles} | {last(cycle)} | "
              f"{last([r['e_rms_true'] for r in rows])} | {last([r['e_rms'] for r in rows])} |", flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:2])
