"""Hand a finished run's learned reference x_r (with u_ff) to other tools: as CSV, as a
MATLAB .mat file or as a reference-player FMU (fmus/ReferencePlayer). The replayed closed
loop as SSP / OSP is reflearn.export.system; a trained DNN generator as a C FMU is
reflearn.export.generator.

The run folder is read as data only (reflearn.run_folder): the reference exported is the
kept one unless an iteration is asked for, of the method with the lowest kept e_rms unless
one is named.

Units everywhere: time in s, x_r in um, u_ff in V (the master's signal units).
"""
from __future__ import annotations

import hashlib
import io
from pathlib import Path

import numpy as np

from ..axes import axis_signals
from ..fmi import build as fmubuild
from ..fmi.description import editor
from ..results import atomic_write_bytes, atomic_write_text, safe_name, write_json
from ..run_folder import PLAYER_TABLE, Kept, RunFolderError, load_reference, plant_fmu

UNITS = {"time": "s", "x_r": "um", "u_ff": "V"}
PLAYER = "ReferencePlayer"
TABLE = PLAYER_TABLE             # the player's table under resources/ (fmus/ReferencePlayer/model.c)
REFERENCE_FORMATS = ("csv", "mat", "fmu")


ExportError = RunFolderError      # one error for a run folder that cannot be read or exported


def provenance(kept: Kept) -> dict:
    """What reproduces the run's iteration when the reference is replayed: the plant FMU (path and
    sha256), its parameters of that iteration with the noise seed, the sample time and the e_rms."""
    fmu = plant_fmu(kept.plant)
    out = {"method": kept.method, "axis": kept.axis or None, "iteration": kept.iteration, "final_iteration": kept.final_iteration,
           "e_rms_um": kept.e_rms, "sample_time_s": kept.step, "sensor_noise_seed": kept.noise_seed,
           "plant_parameters": dict(kept.parameters), "plant_fmu": str(fmu),
           "plant_fmu_sha256": hashlib.sha256(fmu.read_bytes()).hexdigest()}
    return {k: v for k, v in out.items() if v is not None}


def signal_names(kept: Kept) -> tuple[str, str]:
    """The names of the exported reference and feedforward: x_r, u_ff; a scan's axis's own (y_r, u_ff_y),
    the plant's input names, so that a table fed by name drives that axis."""
    if not kept.axis:
        return "x_r", "u_ff"
    s = axis_signals(kept.axis, True)
    return s.reference, s.feedforward


def csv_text(kept: Kept, names: tuple[str, str] = ("x_r", "u_ff"), desired: str | None = None) -> str:
    """time,x_r,u_ff rows (the player FMU's table); with `desired` (a column name), the task x_d as a fourth
    column, which makes the file a transfer source (generator = "reference") and which fmpy's input files skip."""
    cols = [kept.t, kept.x_r, kept.u_ff] + ([kept.x_d] if desired and kept.x_d is not None else [])
    head = ["time", *names] + ([desired] if len(cols) == 4 else [])
    lines = [",".join(head)] + [",".join(map(repr, row)) for row in zip(*(c.tolist() for c in cols))]
    return "\n".join(lines) + "\n"


def write_csv(kept: Kept, out: Path) -> Path:
    """time,x_r,u_ff,x_d (the plant's input names, a scan's axis's: time,y_r,u_ff_y,y_d; units s, um, V, um), rows
    with 17 significant digits (exact float64): fmpy.util.read_csv and `fmpy simulate --input-file` read it as it
    is (x_d is no input: fmpy skips it), and a method starts from it with generator = "reference".
    Units and provenance go beside it, in OUT.json."""
    out = Path(out)
    r, u = names = signal_names(kept)
    d = axis_signals(kept.axis, True).desired if kept.axis else "x_d"
    atomic_write_text(out, csv_text(kept, names, d))
    units = {"time": "s", r: "um", u: "V", **({d: "um"} if kept.x_d is not None else {})}    # the columns written
    write_json(out.with_name(out.name + ".json"),
               {"units": units, "run": str(kept.run_dir), **provenance(kept),
                "hold": "sample and hold: row k from t_k to t_k+1"})
    return out


def write_mat(kept: Kept, out: Path) -> Path:
    """MATLAB: column vectors time [s], x_r [um], u_ff [V] (a scan's axis y: y_r, u_ff_y); Ts [s]; `reference` = [time x_r u_ff]
    for a From Workspace block; `units` and `info` structs saying what is what (`info` also holds
    what reproduces the run: plant FMU and sha256, plant_parameters, noise_seed)."""
    from scipy.io import savemat
    col = lambda a: np.asarray(a, dtype=float).reshape(-1, 1)
    r, u = signal_names(kept)
    data = {
        "time": col(kept.t), r: col(kept.x_r), u: col(kept.u_ff), "Ts": float(kept.step),
        "reference": np.column_stack([kept.t, kept.x_r, kept.u_ff]).astype(float),
        "units": {"time": "s", r: "um", u: "V", "Ts": "s", "reference": "[s, um, V]"},
        "info": {"run": kept.run_dir.name, **provenance(kept),
                 "hold": "sample and hold: x_r(t) = x_r(k) for t_k <= t < t_k+1"},
    }
    buf = io.BytesIO()
    savemat(buf, data, do_compression=True, oned_as="column")
    atomic_write_bytes(Path(out), buf.getvalue())
    return Path(out)


# ---- the reference-player FMU ----

def _player_editor(kept: Kept, fmi_version: int):
    """The player's DefaultExperiment spans the reference, at its step. From a run never reset, the player repeats
    the table with the run's return move between repetitions (its parameters repeat and gap), and its
    DefaultExperiment spans the run's repetitions: played so, the stage runs as the run's stage ran."""
    starts = {} if kept.gap is None else {"repeat": 1, "gap": kept.gap}
    return editor(fmi_version, f"{PLAYER} modelDescription.xml", fixed_step=kept.step, starts=starts,
                  experiment={"startTime": kept.t[0], "stopTime": replay_stop_time(kept), "stepSize": kept.step})


def replay_stop_time(kept: Kept) -> float:
    """The time of the last sample played: the table's, or, from a run never reset, that of the run's last
    repetition (the return moves between them included)."""
    if kept.gap is None:
        return float(kept.t[-1])
    return float(kept.t[0] + (kept.repetitions * (len(kept.t) + kept.gap) - kept.gap - 1) * kept.step)


def player_fmu(kept: Kept, out: Path, fmi_version: int = 2, edit=None) -> Path:
    """The built ReferencePlayer FMU with this reference as its table (resources/reference.csv: time, x_r, u_ff,
    and the task x_d, which the player skips and which makes the FMU a transfer source, generator =
    "reference") and a DefaultExperiment that spans it; edit: a further change to its modelDescription.xml."""
    fmubuild.build_all(log=lambda *_: None)
    template = fmubuild.fmu_path(PLAYER, fmi_version)
    experiment = _player_editor(kept, fmi_version)
    return fmubuild.repack(template, out, {TABLE: csv_text(kept, desired="x_d").encode()},
                           experiment if edit is None else (lambda xml: edit(experiment(xml))))


def default_out(kept: Kept, suffix: str) -> Path:
    axis = f"_{kept.axis}" if kept.axis else ""
    return kept.run_dir / "export" / f"{safe_name(kept.method)}{axis}_iter_{kept.iteration:03d}{suffix}"


def export_reference(run_dir, fmt: str, out=None, iteration: int | None = None, method: str | None = None,
                     fmi_version: int = 2, axis: str | None = None, plant_units: bool = False) -> Path:
    """Write the reference as fmt = "csv", "mat" or "fmu"; returns the file written. plant_units (fmu only): the
    player's outputs in the units of the plant inputs they drive (a stage in m: x_r in m), as --system puts them.
    Default out: RUN_DIR/export/<method>_iter_NNN.{csv,mat} or _fmi<V>.fmu."""
    if fmt not in REFERENCE_FORMATS:
        raise ExportError(f"reference format {fmt!r}: expected one of {', '.join(REFERENCE_FORMATS)}")
    if plant_units and fmt != "fmu":
        raise ExportError(f"plant units are for the player FMU; the {fmt} table is in the master's units (um, V)")
    kept = load_reference(run_dir, iteration, method, axis)
    suffix = {"csv": ".csv", "mat": ".mat", "fmu": f"_fmi{fmi_version}.fmu"}[fmt]
    out = Path(out) if out else default_out(kept, suffix)
    if fmt == "csv":
        return write_csv(kept, out)
    if fmt == "mat":
        return write_mat(kept, out)
    if plant_units:
        from .system import in_plant_units, plant_wiring     # deferred: system builds on this module
        kept, _, edit = in_plant_units(kept, plant_wiring(kept), fmi_version)
        return player_fmu(kept, out, fmi_version, edit)
    return player_fmu(kept, out, fmi_version)
