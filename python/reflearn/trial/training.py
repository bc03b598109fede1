"""The offline DNN of a stage that exists only as recordings: trained on the recordings of
`reflearn trial excite`'s tables (`reflearn train SCENARIO --from-recordings DIR`)."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from ..dnn.network import ModelError
from ..dnn.store import fit_and_save
from ..scenario import Scenario
from .session import excitation_data


def train_from_recordings(resolved: Scenario, root, force=False, log=None) -> list[Path]:
    """The DNN of each generator = 'dnn' method, trained on the recordings in ROOT/recordings.
    The model goes to method.model, or to ROOT/model; one trained on the same recordings and
    [dnn] settings is reused, one trained on others is refused."""
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    methods = [m for m in resolved.methods if m.generator in ("dnn", "forward_dnn")]
    if any(m.generator == "forward_dnn" for m in methods):
        raise ModelError("generator 'forward_dnn' needs open-loop runs with a u_ff input: not from wave-generator "
                         "recordings")
    if not methods:
        raise ModelError("the scenario has no method with generator = 'dnn'")
    t0 = time.perf_counter()
    data, used = excitation_data(resolved, root, log)
    ts = resolved.trial.sample_time
    key = json.loads(json.dumps({"source": "recordings", "recordings_data_sha256": [u["data_sha256"] for u in used],
                                 "sample_time": ts, "dnn": resolved.dnn.to_dict()}))
    out = []
    for method in methods:
        model_dir = Path(method.model) if method.model else Path(root) / "model"
        meta = model_dir / "model.json"
        if meta.exists() and not force:
            if json.loads(meta.read_text()).get("key") == key:
                out.append(model_dir)
                continue
            raise ModelError(f"{model_dir}: trained on other recordings or [dnn] settings; retrain with "
                             "`reflearn train SCENARIO --from-recordings DIR --force` or remove the folder")
        log(f"reflearn: training the DNN into {model_dir} from {len(used)} recordings in {root}")
        out.append(fit_and_save(resolved.dnn, data, ts, model_dir, key, log, "x_r", time.perf_counter() - t0,
                                {"recordings": used}))
    return out
