"""Trained models on disk: a folder per model, keyed on what it was trained for, trained when
absent and refused when stale (a different plant, its parameters, sample time or [dnn] section; the plant is what
defines its behaviour, `plant_identity`, not its archive's bytes).

A folder holds model.json (the key, features, units, training figures), network.npz (the
network: reflearn.dnn.network), model.onnx (derived from it, for onnxruntime), training_data.npz
and training_loss.png."""
from __future__ import annotations

import hashlib
import json
import sys
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..results import save_figure, write_json, write_npz
from .data import SCAN_TRAINING, collect, collect_axes, data_hash
from .family import Family
from .features import DERIVATIVE_CUTOFF, LOOKAHEAD, feature_names, feature_units
from .generator import FORMAT
from .network import ModelError

KINDS = {"inverse": "x_r", "forward": "u_ff"}   # model kind -> the input it learns to produce
FAMILY_KEYS = ("family", "band", "stroke", "speed")     # [dnn] keys of the tasks family (dnn.family)


@dataclass
class StoredModel:
    path: Path
    mismatch: list[str] = field(default_factory=list)   # key fields that differ (reuse_model = true)


def _members_digest(z: zipfile.ZipFile, prefix: str) -> str | None:
    names = sorted(n for n in z.namelist() if n.startswith(prefix) and not n.endswith("/"))
    if not names:
        return None
    h = hashlib.sha256()
    for n in names:
        h.update(n.encode() + b"\0" + hashlib.sha256(z.read(n)).digest())
    return h.hexdigest()


def plant_identity(path: Path) -> dict:
    """What defines the plant FMU's behaviour, not its archive's bytes (which a rebuild with
    another compiler, zip tool or timestamp changes): its modelDescription.xml and its C
    sources; an FMU without sources is its binaries."""
    with zipfile.ZipFile(path) as z:
        ident = {"plant_model_description_sha256": hashlib.sha256(z.read("modelDescription.xml")).hexdigest()}
        sources = _members_digest(z, "sources/")
        if sources:
            ident["plant_sources_sha256"] = sources
        else:
            ident["plant_binaries_sha256"] = _members_digest(z, "binaries/")
    return ident


def model_key(dnn, plant, kind: str = "inverse", family: Family | None = None, experience=None) -> dict:
    """What a model is trained for: the plant's identity and parameters, its sample time and the
    [dnn] keys that differ from their defaults (dnn: a scenario.DnnSpec; a key added later with a
    default leaves the keys of models trained before it as they were), the tasks family as resolved
    (its band drawn from the identified loop: dnn.family), and the earlier runs' pairs it adds (experience: a
    reflearn.experience.Experience, keyed by its data, not by the run folders' paths)."""
    changed = {k: v for k, v in dnn.changed_dict().items() if k != "from_runs"}
    if kind == "forward":          # the tasks family is the inverse DNN's: a Forward-DNN keeps its NURBS runs
        changed = {k: v for k, v in changed.items() if k not in FAMILY_KEYS}
    key = {"kind": kind, **plant_identity(plant.path), "plant_parameters": plant.parameters,
           "sample_time": plant.step, "dnn": changed}
    if family is not None:
        key["training_family"] = family.as_key()
    if experience is not None:
        key["from_runs"] = experience.key()
    if kind == "inverse":      # keep the keys of models trained before Forward-DNN existed
        del key["kind"]
    return key


def _what_changed(key: dict, old: dict) -> str:
    """e.g. "plant_sources_sha256 (the plant's C sources), plant_parameters.k (1.0 -> 1.2)"."""
    meaning = {"plant_model_description_sha256": "the plant's modelDescription.xml",
               "plant_sources_sha256": "the plant's C sources", "plant_binaries_sha256": "the plant's binaries"}
    out = []
    for k in sorted(set(key) | set(old)):
        a, b = old.get(k), key.get(k)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{k}.{n} ({a.get(n)!r} -> {b.get(n)!r})" for n in sorted(set(a) | set(b)) if a.get(n) != b.get(n)]
        elif k.endswith("_sha256"):
            out.append(f"{k} ({meaning[k]})" if k in meaning else k)
        else:
            out.append(k if isinstance(a, (dict, list)) or isinstance(b, (dict, list)) else f"{k} ({a!r} -> {b!r})")
    return ", ".join(out)


def key_digest(key: dict) -> str:
    """12 hex digits of the sha256 of a model's key (what a cached model folder is named by)."""
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]


def default_model_dir(key: dict) -> Path:
    return Path("models") / f"{'dnn' if 'kind' not in key else 'fwd'}-{key_digest(key)}"


def ensure_model(resolved, method, plant, force=False, log=None, kind: str = "inverse",
                 family: Family | None = None, experience=None) -> StoredModel:
    """The scenario's model folder for `plant`, trained first when absent; a stale one is refused
    (or, with the method's reuse_model, used and its mismatch reported). resolved and method: the
    scenario.Scenario and its scenario.MethodSpec (the run layer's objects, read by attribute).

    kind = "inverse": the closed loop's inverse (x -> x_r, the Offline-DNN); kind = "forward":
    the open-loop stage's inverse (x -> u, the Forward-DNN of [27]): `plant` must then be the
    stage with the servo off (`dnn.open_loop_parameters`), which the caller builds. `family`: the resolved
    tasks family of [dnn] family = "tasks" (None: the paper's NURBS); `experience`: the pairs of [dnn]
    from_runs (reflearn.experience), added to the training runs."""
    log = log or _log
    key = json.loads(json.dumps(model_key(resolved.dnn, plant, kind, family, experience)))   # as read back from JSON
    model_dir = Path(method.model) if method.model else default_model_dir(key)
    found = None if force else stored_model(model_dir, key, method.reuse_model, log)
    return found or StoredModel(train_model(resolved.dnn, plant, model_dir, key, log, KINDS[kind], family,
                                            experience))


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def stored_model(model_dir: Path, key: dict, reuse: bool = False, log=_log,
                 retrain: str = "reflearn train SCENARIO --force") -> StoredModel | None:
    """The model in `model_dir` if it was trained for `key` (or `reuse`, a method's reuse_model, says to
    take it anyway); None when there is none; ModelError naming what changed, and `retrain`, when stale."""
    meta = model_dir / "model.json"
    if not meta.exists():
        return None
    old = json.loads(meta.read_text()).get("key") or {}
    if old == key:
        return StoredModel(model_dir)
    changed = [k for k in sorted(set(key) | set(old)) if key.get(k) != old.get(k)]
    what = _what_changed(key, old) or "setup"
    if reuse:
        log(f"reflearn: using {model_dir} although it was trained on a different {what} (reuse_model)")
        return StoredModel(model_dir, changed)
    raise ModelError(f"{model_dir}: trained on a different {what}; retrain with `{retrain}` or remove the folder")


def axis_model_keys(resolved, method, plant, axes) -> tuple[Path, list[dict]]:
    """The folder of a scan's per-axis models (method.model, or models/dnn-HASH of the key and the axes) and
    each axis's key (model_key's with the training runs' spec and the axis), as they read back from JSON."""
    base = {**model_key(resolved.dnn, plant), "training_runs": SCAN_TRAINING}
    folder = Path(method.model) if method.model else default_model_dir({**base, "axes": list(axes.names)})
    return folder, [json.loads(json.dumps({**base, "axis": a})) for a in axes.names]


def ensure_axis_models(resolved, method, plant, axes, force=False, log=None) -> tuple[StoredModel, list[StoredModel]]:
    """One inverse model per axis of a multi-axis plant (the Offline-DNN of each axis: its own x -> x_r, the
    other axes' motion a disturbance it sees in its data), trained first when absent from one set of runs
    on 2-D NURBS trajectories (scans.random_nurbs_2d: both axes move at once, with [dnn]'s seeds and
    duration). Each key is model_key's with the axis; the models lie in one folder, a model folder per axis
    (x/, y/): `method.model`, or models/dnn-HASH with the hash of the key and the axes. Returns that folder
    (with the mismatches of all axes) and the models."""
    log = log or _log
    folder, keys = axis_model_keys(resolved, method, plant, axes)
    dirs = [folder / a for a in axes.names]
    found = [None if force else stored_model(d, k, method.reuse_model, log) for d, k in zip(dirs, keys)]
    if all(found):
        return StoredModel(folder, sorted({k for m in found for k in m.mismatch})), found
    cfg, t0 = resolved.dnn, time.perf_counter()
    log(f"reflearn: training a DNN per axis ({', '.join(axes.names)}) from {len(cfg.train_seeds)} runs of "
        f"{cfg.train_duration} s on 2-D NURBS")
    data = collect_axes(plant, axes, list(cfg.train_seeds), cfg.train_duration, log)
    seconds = time.perf_counter() - t0
    models = [f or StoredModel(fit_and_save(cfg, data[i], plant.step, d, k, log, collect_seconds=seconds,
                                            extra={"axis": axes.names[i]}))
              for i, (f, d, k) in enumerate(zip(found, dirs, keys))]
    return StoredModel(folder, sorted({k for m in models for k in m.mismatch})), models


def train_model(cfg, plant, model_dir: Path, key: dict, log, drive: str = "x_r", family: Family | None = None,
                experience=None) -> Path:
    """Collect data on `plant`, train, and write the model folder; returns it (cfg: the [dnn] section,
    a scenario.DnnSpec; family: the tasks family's runs instead of NURBS, with the linear part fitted first;
    experience: earlier runs' pairs added to them)."""
    t0 = time.perf_counter()
    what = "NURBS" if family is None else f"task waves up to {family.band:.0f} Hz over {family.stroke[0]:g}-" \
                                          f"{family.stroke[1]:g} um"
    log(f"reflearn: training the DNN into {model_dir} ({len(cfg.train_seeds)} runs of {cfg.train_duration} s "
        f"on {what})")
    data = collect(plant, list(cfg.train_seeds), cfg.train_duration, log, drive=drive, family=family)
    if experience is not None:
        added = experience.as_data()
        log(f"reflearn: adding {len(added['x'])} iterations of earlier runs to the training runs")
        data = {k: data[k] + added[k] for k in data}
    return fit_and_save(cfg, data, plant.step, model_dir, key, log, drive, time.perf_counter() - t0,
                        family=family)


def fit_and_save(cfg, data: dict, sample_time: float, model_dir: Path, key: dict, log, drive: str = "x_r",
                 collect_seconds: float = 0.0, extra: dict | None = None, family: Family | None = None) -> Path:
    """Train on collected data ({"x": [...], "x_r": [...]}, from the plant or from recordings)
    and write the model folder; `extra` goes into model.json; `family`: data of the tasks family, trained
    as it asks (the residual's linear part fitted first, its own derivative cut-off: dnn.family).
    Returns the folder."""
    cutoff = DERIVATIVE_CUTOFF if family is None else family.derivative_cutoff
    from .train import loss_figure, train       # deferred: imports torch
    t1 = time.perf_counter()
    t0 = t1 - collect_seconds
    _, network, history = train(data, sample_time, tuple(cfg.hidden), cfg.epochs, cfg.batch_size,
                                cfg.learning_rate, cfg.patience, cfg.seed,
                                schedule=cfg.schedule, log=log, linear=family is not None,
                                derivative_cutoff=cutoff, lags=family.history if family else ())
    t2 = time.perf_counter()
    model_dir.mkdir(parents=True, exist_ok=True)
    network.save(model_dir)
    network.to_onnx(model_dir / "model.onnx")
    write_npz(model_dir / "training_data.npz", {"seeds": np.array(cfg.train_seeds),
                                                 **{f"x_{i}": x for i, x in enumerate(data["x"])},
                                                 **{f"x_r_{i}": r for i, r in enumerate(data["x_r"])}})
    save_figure(loss_figure(history), model_dir / "training_loss.png")
    lags = network.history
    meta = {"format": FORMAT, "key": key, "sample_time": sample_time, "features": feature_names(lags),
            "feature_units": feature_units(lags), "history": list(lags), "output": drive,
            "output_unit": "um" if drive == "x_r" else "V",
            "derivative_cutoff_hz": cutoff, "lookahead": LOOKAHEAD, "training_data_sha256": data_hash(data),
            "train_seeds": list(cfg.train_seeds), "hidden": list(cfg.hidden), "epochs_run": len(history["train"]),
            "best_val_loss": history["best_val"], "device": history["device"],
            "seconds": {"collect": t1 - t0, "train": t2 - t1}, **(extra or {})}
    write_json(model_dir / "model.json", meta)      # last: a folder with model.json is complete
    log(f"reflearn: DNN trained in {t2 - t1:.1f} s ({meta['epochs_run']} epochs, data {t1 - t0:.1f} s)")
    return model_dir
