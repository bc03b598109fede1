"""The offline DNN of a stage that exists only as recordings: trained on the recordings of
`reflearn trial excite`'s tables (`reflearn train SCENARIO --from-recordings DIR`), and with `--from-runs
TRIAL_DIR...` (or [dnn] from_runs) on what the learners of the stage's earlier trials converged to as well. A
scan's DNN is one model per axis (FOLDER/x, FOLDER/y, as dnn.store.ensure_axis_models writes for a simulated
stage), each trained on its axis's columns of the same recordings."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from .. import registry
from ..dnn.network import ModelError
from ..dnn.store import fit_and_save, stored_model
from ..experience import read_trial_experience
from ..scenario import Scenario
from .session import training_runs, excitation_data


RETRAIN = "reflearn train SCENARIO --from-recordings DIR --force"


def train_from_recordings(resolved: Scenario, root, force=False, log=None) -> list[Path]:
    """The DNN of each generator = 'dnn' method, trained on the recordings in ROOT/recordings (and the kept
    trials of [dnn] from_runs' trial folders). The model goes to method.model, or to ROOT/model (with trial
    folders ROOT/model+runs-HASH, HASH their pairs'; for a scan: a model folder per axis in it, key with
    "axis"); one trained on the same recordings and [dnn] settings is reused, one trained on others is
    refused. Returns the model folders (a scan's: the folder of its axes' folders)."""
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    methods = [m for m in resolved.methods if registry.generator(m.generator).prepares in ("inverse", "forward")]
    if any(registry.generator(m.generator).prepares == "forward" for m in methods):
        raise ModelError("generator 'forward_dnn' needs open-loop runs with a u_ff input: not from wave-generator "
                         "recordings")
    if not methods:
        raise ModelError("the scenario has no method with generator = 'dnn'")
    if resolved.dnn.family != "nurbs":
        raise ModelError(f"dnn.family = {resolved.dnn.family!r} trains on a simulated plant only; recordings of "
                         "`reflearn trial excite` are the NURBS of dnn.family = 'nurbs'")
    t0 = time.perf_counter()
    data, used = excitation_data(resolved, root, log)
    ts, axes = resolved.trial.sample_time, resolved.axes
    key = {"source": "recordings", "recordings_data_sha256": [u["data_sha256"] for u in used],
           "sample_time": ts, "dnn": {k: v for k, v in resolved.dnn.changed_dict().items() if k != "from_runs"},
           **training_runs(axes)}
    if resolved.dnn.from_runs:      # the stage's own trials: what its learners converged to (reflearn.experience)
        if axes.multi:
            raise ModelError("dnn.from_runs: a scan's DNN from recordings takes no trial folders yet")
        log(f"reflearn: adding the kept trials of {len(resolved.dnn.from_runs)} trial folders to the recordings")
        experience = read_trial_experience(resolved.dnn.from_runs, ts, log)
        data = [{k: data[0][k] + experience.as_data()[k] for k in data[0]}]
        key["from_runs"] = experience.key()
    seconds = time.perf_counter() - t0
    out = []
    for method in methods:
        folder = Path(method.model) if method.model else Path(root) / (
            f"model+runs-{key['from_runs']['sha256'][:12]}" if "from_runs" in key else "model")
        if axes.multi:
            models = [(folder / a, json.loads(json.dumps({**key, "axis": a})), {"axis": a}) for a in axes.names]
        else:
            models = [(folder, json.loads(json.dumps(key)), {})]
        todo = [m for m in models if force or not stored_model(*m[:2], retrain=RETRAIN)]
        for model_dir, k, extra in todo:
            log(f"reflearn: training the DNN{' of axis ' + extra['axis'] if extra else ''} into {model_dir} from "
                f"{len(used)} recordings in {root}")
            i = axes.names.index(extra.get("axis", axes.names[0]))
            fit_and_save(resolved.dnn, data[i], ts, model_dir, k, log, "x_r", seconds,
                         {"recordings": used, **extra})
        out.append(folder)
    return out

