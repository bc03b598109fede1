"""A stand-in for a real stage's wave generator and data recorder: the bundled PiezoStage FMU.

Plays a wave-generator table written by `reflearn trial start | update | excite` (one value per
line, um) on the FMU with fmpy.simulate_fmu (outside reflearn's master), and writes what a
vendor's data recorder might export: columns t [s], target [m] (the set point the controller
saw), pos [m] (measured position), volt [V]; twice the table's sample rate (each sample held);
started LATE recorder samples after the wave generator; three header lines; ';' as delimiter.
With a .mat output: tt [ms], xset [mm], xpos [nm], drive [V].

    python scripts/simulated_stage.py TABLE.txt RECORDING.csv --seed N [--late 37]

--seed is the FMU's noise_seed: `reflearn run` gives iteration j the seed j (master.noise_seed_for),
so trial j played with --seed j is the same experiment as run's iteration j.
"""
import argparse
from pathlib import Path

import numpy as np
from fmpy import simulate_fmu
from scipy.io import savemat

TS = 1e-4          # the table's sample time (scenarios/trial_hybrid.toml: trial.sample_time)
LATE = 37          # recorder samples (at twice the rate) between the wave generator's start and the recorder's


def _fmu():
    from reflearn.fmi import build as fmubuild
    return fmubuild.bundled_fmu("PiezoStage", 2)


def play(table_txt, seed, out, late=LATE, ratio=2, parameters=None, edit=None, fmt=None):
    """Play a wave-generator table on the simulated stage and write what its data recorder would.

    The table (one value per line, um) is the FMU's input; noise_seed = seed, as `reflearn run`
    gives iteration `seed`. The recorder samples at `ratio` x the rate (holding each sample) and
    starts `late` of its samples after the table (negative: before, the stage at rest at the first
    value). `edit(columns)` may spoil the columns (um, V, s) before they are written."""
    table_values = np.loadtxt(table_txt)
    n = len(table_values)
    values = np.concatenate([table_values, np.full(400, table_values[-1])])   # the generator holds its last value
    t = np.arange(len(values)) * TS
    table = np.zeros(len(values), dtype=[("time", float), ("x_r", float), ("u_ff", float), ("d", float)])
    table["time"], table["x_r"] = t, values
    res = simulate_fmu(str(_fmu()), stop_time=t[-1], step_size=TS, output_interval=TS,
                       input=table, output=["x", "u"], start_values={"noise_seed": seed, **(parameters or {})})
    cols = {"target": values, "pos": res["x"], "volt": res["u"]}
    cols = {k: np.repeat(v, ratio) for k, v in cols.items()}
    if late >= 0:
        cols = {k: v[late:] for k, v in cols.items()}
    else:   # the recorder started first: the stage rests at the first set point (noise of another seed)
        rest = values[0] + 0.002 * np.random.default_rng(seed + 10_000).standard_normal(-late)
        cols = {k: np.concatenate([np.full(-late, v[0]) if k != "pos" else rest, v]) for k, v in cols.items()}
    cols = {k: v[:ratio * n] for k, v in cols.items()}    # it records as long as the table lasts
    cols["t"] = np.arange(len(cols["pos"])) * TS / ratio
    if edit:
        edit(cols)
    out = Path(out)
    if (fmt or out.suffix) == ".mat":
        savemat(out, {"tt": cols["t"] * 1e3, "xpos": cols["pos"] * 1e3, "xset": cols["target"] * 1e-3,
                      "drive": cols["volt"], "header": "simulated data recorder"}, oned_as="column")
    else:
        lines = ["# data recorder export (simulated PiezoStage)", f"# sample rate {ratio / TS:g} Hz",
                 "# axis 1, units: s; m; m; V", "t;target;pos;volt"]
        lines += [f"{a:.8f};{b * 1e-6:.12e};{c * 1e-6:.12e};{d:.9g}"
                  for a, b, c, d in zip(cols["t"], cols["target"], cols["pos"], cols["volt"])]
        out.write_text("\n".join(lines) + "\n")
    return out



def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("table", help="a wave-generator table (.txt, one value per line, um)")
    p.add_argument("out", help="the recording to write (.csv or .mat)")
    p.add_argument("--seed", type=int, default=1, help="the FMU's noise_seed")
    p.add_argument("--late", type=int, default=LATE, help="recorder samples the recorder starts after the table "
                                                          "(negative: before)")
    p.add_argument("--set", action="append", default=[], metavar="PARAMETER=VALUE", help="an FMU parameter")
    a = p.parse_args(argv)
    params = {k: float(v) for k, v in (s.split("=", 1) for s in a.set)}
    print(play(a.table, a.seed, a.out, late=a.late, parameters=params))


if __name__ == "__main__":
    main()
