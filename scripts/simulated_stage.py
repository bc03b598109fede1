"""A stand-in for a real stage's wave generator and data recorder: the bundled PiezoStage FMU, or
the bundled XYStage FMU for a scan (one wave-generator table and recorder channel per axis).

Plays the wave-generator tables written by `reflearn trial start | update | excite` (one value per
line, um; one table per axis) on the FMU with fmpy.simulate_fmu (outside reflearn's master), and
writes what a vendor's data recorder might export: columns t [s], target [m] (the set point the
controller saw), pos [m] (measured position), volt [V] (and target_y, pos_y, volt_y for axis y);
twice the table's sample rate (each sample held); started LATE recorder samples after the wave
generators (one trigger for all channels); three header lines; ';' as delimiter. With a .mat output:
tt [ms], xset [mm], xpos [nm], drive [V] (and yset, ypos, drive_y).

    python scripts/simulated_stage.py TABLE.txt RECORDING.csv --seed N [--late 37] [--state STAGE.npz | --reset] [--cycles K]
    python scripts/simulated_stage.py TABLE_x.txt TABLE_y.txt RECORDING.csv --seed N     # the XYStage

The stage is never reset between trials, as hardware is not: its FMU state (hysteresis, creep, servo, noise
stream and time) is kept in a state file, by default simulated_stage.npz in the recording's folder (--state
names another). Where the file exists the FMU starts from the state it holds (--seed then changes nothing), and
the state after the table is written back. --reset plays each trial from rest instead, as `reflearn run`'s
iterations are by default (run.reset): --seed N is then its noise_seed, and `reflearn run` gives iteration j
the seed j (reflearn.profile.PlantProfile.noise_seed_for), so trial j played with --reset --seed j is the same
experiment as run's iteration j.

--cycles K plays the table K times back to back (a wave generator's cycle count, a cyclic trial's
trial.settle_cycles + trial.cycles), the recorder capturing all K.
"""
import argparse
import sys
from pathlib import Path

import numpy as np
from fmpy import simulate_fmu
from scipy.io import savemat

from reflearn.axes import SINGLE, XY

TS = 1e-4          # the table's sample time (scenarios/trial_hybrid.toml: trial.sample_time)
LATE = 37          # recorder samples (at twice the rate) between the wave generator's start and the recorder's
STATE_FILE = "simulated_stage.npz"    # the stage's state between trials, in the recording's folder by default
STAGES = {1: ("PiezoStage", SINGLE), 2: ("XYStage", XY)}     # the FMU that plays one table, or one per axis
# the recorder's channels per axis: CSV columns (set point, position, voltage) and .mat variables
COLUMNS = [("target", "pos", "volt"), ("target_y", "pos_y", "volt_y")]
MAT_NAMES = [("xset", "xpos", "drive"), ("yset", "ypos", "drive_y")]


def _fmu(name="PiezoStage"):
    from reflearn.fmi import build as fmubuild
    return fmubuild.bundled_fmu(name, 2)


def _simulate(stage, state, **kwargs):
    """simulate_fmu, from the stage state in the file `state` where it exists (and writing the state after back
    to it); without `state`, from rest."""
    if state is None:
        return simulate_fmu(str(_fmu(stage)), **kwargs)
    import shutil
    from fmpy import extract, instantiate_fmu, read_model_description
    state, unzipdir = Path(state), extract(str(_fmu(stage)))
    try:
        fmu = instantiate_fmu(unzipdir, read_model_description(unzipdir), "CoSimulation")
        saved, t0 = None, 0.0
        if state.exists():
            with np.load(state, allow_pickle=False) as z:
                saved, t0, kept = z["fmu_state"].tobytes(), float(z["time"]), str(z["stage"]) if "stage" in z else None
            if kept != stage:
                sys.exit(f"simulated_stage: {state} holds the state of {kept or 'another stage'}, not {stage}: "
                         "name another --state, or remove it to start from rest")
            print(f"simulated_stage: {stage} runs on from {state} (t = {t0:.6g} s)", file=sys.stderr)
        table = kwargs["input"].copy()
        table["time"] += t0
        if saved is not None:   # a running stage takes no parameters: its seed and settings are the first trial's
            given = {k: v for k, v in kwargs.pop("start_values").items() if k != "noise_seed"}
            if given:
                print(f"simulated_stage: {', '.join(given)} not set: the stage runs on from {state}", file=sys.stderr)
        res = simulate_fmu(unzipdir, fmu_instance=fmu, fmu_state=saved, terminate=False, **{
            **kwargs, "input": table, "start_time": t0, "stop_time": t0 + kwargs["stop_time"]})
        st = fmu.getFMUState()
        partial = state.with_name(state.name + ".partial")    # renamed into place: a kill leaves the last state whole
        with open(partial, "wb") as f:     # the name as given (np.savez would add .npz to a path without it)
            np.savez(f, fmu_state=np.frombuffer(fmu.serializeFMUState(st), np.uint8), time=t0 + kwargs["stop_time"],
                     stage=np.array(stage))
        partial.replace(state)
        fmu.freeFMUState(st)
        fmu.terminate()
        fmu.freeInstance()
    finally:
        shutil.rmtree(unzipdir, ignore_errors=True)
    return res


def play(table_txt, seed, out, late=LATE, ratio=2, parameters=None, edit=None, fmt=None, state=None, cycles=1):
    """Play a wave-generator table (or a list of them, one per axis: the XYStage) on the simulated stage
    and write what its data recorder would.

    A table (one value per line, um) is its axis's reference input; noise_seed = seed, as `reflearn run`
    gives iteration `seed`. The recorder samples at `ratio` x the rate (holding each sample) and
    starts `late` of its samples after the tables (negative: before, the stage at rest at the first
    value). `edit(columns)` may spoil the columns (um, V, s) before they are written. `state`: the file that
    keeps the stage between trials (the module's docstring; None: from rest, as --reset); `cycles`: the table
    played so many times back to back."""
    paths = list(table_txt) if isinstance(table_txt, (list, tuple)) else [table_txt]
    stage, axes = STAGES[len(paths)]
    tables = [np.tile(np.loadtxt(p), cycles) for p in paths]
    n = len(tables[0])
    if any(len(v) != n for v in tables):
        raise ValueError(f"{', '.join(map(str, paths))}: tables of {[len(v) for v in tables]} samples, not one length")
    values = [np.concatenate([v, np.full(400, v[-1])]) for v in tables]    # each generator holds its last value
    t = np.arange(len(values[0])) * TS
    table = np.zeros(len(t), dtype=[("time", float)] + [(name, float) for name in axes.inputs()])
    table["time"] = t
    for s, v in zip(axes.signals, values):
        table[s.reference] = v
    res = _simulate(stage, state, stop_time=t[-1], step_size=TS, output_interval=TS, input=table,
                    output=[n for s in axes.signals for n in (s.measured, s.voltage)],
                    start_values={"noise_seed": seed, **(parameters or {})})
    cols, rest_at = {}, {}
    for (target, pos, volt), s, v in zip(COLUMNS, axes.signals, values):
        cols.update({target: v, pos: res[s.measured], volt: res[s.voltage]})
        rest_at[pos] = v[0]
    cols = {k: np.repeat(v, ratio) for k, v in cols.items()}
    if late >= 0:
        cols = {k: v[late:] for k, v in cols.items()}
    else:   # the recorder started first: the stage rests at the first set point (noise of another seed)
        rng = np.random.default_rng(seed + 10_000)
        cols = {k: np.concatenate([rest_at[k] + 0.002 * rng.standard_normal(-late) if k in rest_at
                                   else np.full(-late, v[0]), v]) for k, v in cols.items()}
    # it records as long as the table lasts (a table played back to back: a little longer, as its user would set
    # it, so that the last cycle is whole although the recorder started late)
    cols = {k: v[:ratio * n + (max(late, 0) if cycles > 1 else 0)] for k, v in cols.items()}
    cols["t"] = np.arange(len(cols["pos"])) * TS / ratio
    if edit:
        edit(cols)
    out = Path(out)
    used = COLUMNS[:len(paths)]
    if (fmt or out.suffix) == ".mat":
        data = {"tt": cols["t"] * 1e3}
        for (target, pos, volt), (mset, mpos, mdrive) in zip(used, MAT_NAMES):
            data.update({mpos: cols[pos] * 1e3, mset: cols[target] * 1e-3, mdrive: cols[volt]})
        savemat(out, {**data, "header": "simulated data recorder"}, oned_as="column")
    else:
        names = ["t"] + [c for axis in used for c in axis]
        units = ["s"] + ["m", "m", "V"] * len(used)
        lines = [f"# data recorder export (simulated {stage})", f"# sample rate {ratio / TS:g} Hz",
                 f"# {'axis 1' if len(used) == 1 else 'axes 1, 2'}, units: {'; '.join(units)}", ";".join(names)]
        scale = {"t": None, **{c: 1e-6 for axis in used for c in axis[:2]}, **{axis[2]: None for axis in used}}
        fmt_cell = {None: lambda v: f"{v:.9g}", 1e-6: lambda v: f"{v * 1e-6:.12e}"}
        fmt_cell_t = lambda v: f"{v:.8f}"  # noqa: E731
        rows = zip(*(cols[c] for c in names))
        lines += [";".join([fmt_cell_t(r[0])] + [fmt_cell[scale[c]](v) for c, v in zip(names[1:], r[1:])])
                  for r in rows]
        out.write_text("\n".join(lines) + "\n")
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("files", nargs="+", metavar="TABLE... RECORDING",
                   help="the wave-generator table (.txt, one value per line, um; two for the XYStage: x then y), "
                        "then the recording to write (.csv or .mat)")
    p.add_argument("--seed", type=int, default=1, help="the FMU's noise_seed")
    p.add_argument("--late", type=int, default=LATE, help="recorder samples the recorder starts after the table "
                                                          "(negative: before)")
    p.add_argument("--set", action="append", default=[], metavar="PARAMETER=VALUE", help="an FMU parameter")
    kept = p.add_mutually_exclusive_group()
    kept.add_argument("--state", metavar="STAGE.npz", help="keep the stage between trials in this file (it is read "
                                                           f"where it exists and written after the table; default "
                                                           f"{STATE_FILE} in the recording's folder)")
    kept.add_argument("--reset", action="store_true", help="play the table on the stage from rest (--seed is its "
                                                           "noise seed), not where the last trial left it")
    p.add_argument("--cycles", type=int, default=1, help="play the table this many times back to back")
    a = p.parse_args(argv)
    if a.cycles < 1:
        p.error(f"--cycles {a.cycles}: expected at least 1")
    if len(a.files) not in (2, 3):
        p.error("expected TABLE RECORDING (the PiezoStage) or TABLE_X TABLE_Y RECORDING (the XYStage)")
    params = {k: float(v) for k, v in (s.split("=", 1) for s in a.set)}
    tables, recording = a.files[:-1], Path(a.files[-1])
    state = None if a.reset else Path(a.state) if a.state else recording.parent / STATE_FILE
    if state is not None and not state.exists():
        print(f"simulated_stage: the stage starts from rest; its state is kept in {state} (--reset: from rest "
              "every time)", file=sys.stderr)
    print(play(tables if len(tables) > 1 else tables[0], a.seed, recording, late=a.late, parameters=params,
               state=state, cycles=a.cycles))


if __name__ == "__main__":
    main()
