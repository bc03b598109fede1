"""Offline learning: a DNN that inverts the closed loop (Section 3, 5.2), torch -> ONNX -> onnxruntime.

Data: the bundled (or scenario's) plant run with x_r = x_d on seeded random NURBS
trajectories; the measured x is recorded. Features at sample k (NARX-style, 27 of them):
(x, x', x'') at k, k+1, ..., k+8, with x' and x'' from a zero-phase low-pass (cut-off
`DERIVATIVE_CUTOFF`) and central differences, which keeps the 2 nm sensor noise out of
the derivatives. Target: the reference x_r(k) that produced them.
At generation time the same features are built from a new x_d (noise free, so by plain
central differences: `desired_features`), and the network gives x_r_off.

Network: an MLP (tanh) that predicts the residual x_r(k) - x(k); the input normalisation and
the skip connection are inside the exported ONNX graph, whose output is x_r itself. The
paper's Table 2 was not extracted, so the size (3 x 64) is ours, chosen by measurement: it
reaches the offline targets on the bundled stage; smaller nets lose accuracy, larger ones gain little.
The ONNX graph is written with onnx.helper from the trained weights (Gemm + Tanh), checked
with the onnx checker, and run by onnxruntime; a test checks torch and onnxruntime agree.
"""
from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from .components import Command
from .signals import zero_phase_lowpass

LOOKAHEAD = 8
DERIVATIVE_CUTOFF = 300.0  # Hz
FORMAT = "reflearn-dnn/1"


class ModelError(RuntimeError):
    pass


def features(x: np.ndarray, sample_time: float) -> np.ndarray:
    """(N, 27): x, x', x'' at k..k+8 (units um, um/s, um/s^2), last samples held at the end."""
    xf = zero_phase_lowpass(np.asarray(x, float), DERIVATIVE_CUTOFF, sample_time)
    d1 = np.gradient(xf, sample_time)
    d2 = np.gradient(d1, sample_time)
    base = np.column_stack([np.asarray(x, float), d1, d2])
    n = len(x)
    idx = np.minimum(np.arange(n)[:, None] + np.arange(LOOKAHEAD + 1)[None, :], n - 1)
    return base[idx].reshape(n, 3 * (LOOKAHEAD + 1))   # [x(k), x'(k), x''(k), x(k+1), ...]


# x_d is noise free: its derivatives are plain central differences, so the same features can
# be built causally, DESIRED_DELAY samples late, by a generator FMU that receives x_d sample by sample.
DESIRED_DELAY = LOOKAHEAD + 1


def _desired_base(x: np.ndarray, sample_time: float) -> np.ndarray:
    """(N, 3): x, x', x'' by central differences, x held before the start and after the end."""
    xe = np.concatenate([x[:1], x, np.repeat(x[-1:], LOOKAHEAD + 1)])
    d1 = (xe[2:] - xe[:-2]) / (2 * sample_time)
    d2 = (xe[2:] - 2 * xe[1:-1] + xe[:-2]) / sample_time ** 2
    return np.column_stack([xe[1:-1], d1, d2])


def desired_features(x_d: np.ndarray, sample_time: float) -> np.ndarray:
    """(N, 27): the features of a desired trajectory, laid out as features()."""
    x_d = np.asarray(x_d, float)
    base = _desired_base(x_d, sample_time)
    n = len(x_d)
    idx = np.arange(n)[:, None] + np.arange(LOOKAHEAD + 1)[None, :]
    return base[idx].reshape(n, 3 * (LOOKAHEAD + 1))


class DesiredFeatureStream:
    """desired_features() one sample at a time: push x_d(k), get the features of k - DESIRED_DELAY."""

    def __init__(self, sample_time: float):
        self.sample_time = sample_time
        self.buffer: list[float] = []

    def push(self, x_d: float) -> np.ndarray | None:
        self.buffer.append(float(x_d))
        k = len(self.buffer) - 1 - DESIRED_DELAY
        if k < 0:
            return None
        window = np.array([self.buffer[max(k + i, 0)] for i in range(-1, LOOKAHEAD + 2)])
        ts = self.sample_time
        d1 = (window[2:] - window[:-2]) / (2 * ts)
        d2 = (window[2:] - 2 * window[1:-1] + window[:-2]) / ts ** 2
        return np.column_stack([window[1:-1], d1, d2]).reshape(1, -1)


def feature_names() -> list[str]:
    return [f"{s}(k+{i})" for i in range(LOOKAHEAD + 1) for s in ("x", "dx", "ddx")]


# ---------------- data ----------------
def collect(plant, seeds, duration: float, log=print, drive: str = "x_r") -> dict:
    """Run `plant` on NURBS trajectories fed to `drive` and record x.

    drive = "x_r": the closed loop with x_r = x_d (Offline-DNN data); drive = "u_ff": an open
    loop driven by a voltage trajectory (Forward-DNN data; 0-60 um maps to 0-60 V at the
    stage's 1 um/V static gain). The targets are what was fed in."""
    from .trajectories import NurbsSpec, random_nurbs
    xs, targets = [], []
    for i, seed in enumerate(seeds, 1):
        t, signal_in = random_nurbs(NurbsSpec(seed=int(seed), duration=duration, sample_time=plant.step))
        inputs = {drive: signal_in} if drive == "x_r" else {"x_r": np.zeros_like(signal_in), drive: signal_in}
        x = plant.simulate(inputs)["x"]
        xs.append(x)
        targets.append(signal_in)
        log(f"  collected run {i}/{len(seeds)} (NURBS seed {seed}, {len(t)} samples, driving {drive})")
    return {"x": xs, "x_r": targets}


def data_hash(data: dict) -> str:
    h = hashlib.sha256()
    for a, b in zip(data["x"], data["x_r"]):
        h.update(np.ascontiguousarray(a).tobytes())
        h.update(np.ascontiguousarray(b).tobytes())
    return h.hexdigest()


# ---------------- training ----------------
def train(data: dict, sample_time: float, hidden=(64, 64, 64), epochs=300, batch_size=1024, learning_rate=1e-3,
          patience=30, seed=0, stride=2, log=print):
    """Fit the MLP; returns (torch net, weights as numpy [(W, b) per layer], normalisation, history)."""
    import torch
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    X = np.concatenate([features(x, sample_time)[::stride] for x in data["x"]])
    y = np.concatenate([(r - x)[::stride] for x, r in zip(data["x"], data["x_r"])])
    mean, std = X.mean(0), X.std(0) + 1e-12
    y_scale = float(np.std(y) + 1e-12)
    order = rng.permutation(len(X))
    n_val = max(1, len(X) // 5)
    val, tr = order[:n_val], order[n_val:]
    device = "cuda" if torch.cuda.is_available() else "cpu"
    Xt = torch.tensor((X - mean) / std, dtype=torch.float32, device=device)
    yt = torch.tensor(y / y_scale, dtype=torch.float32, device=device)[:, None]
    layers, width = [], X.shape[1]
    for h in hidden:
        layers += [torch.nn.Linear(width, h), torch.nn.Tanh()]
        width = h
    layers.append(torch.nn.Linear(width, 1))
    net = torch.nn.Sequential(*layers).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=learning_rate)
    best, best_state, wait, history = float("inf"), None, 0, {"train": [], "val": []}
    tr_t = torch.tensor(tr, device=device)
    for epoch in range(1, epochs + 1):
        net.train()
        perm = tr_t[torch.randperm(len(tr_t), device=device)]
        total = 0.0
        for i in range(0, len(perm), batch_size):
            b = perm[i:i + batch_size]
            opt.zero_grad()
            loss = torch.mean((net(Xt[b]) - yt[b]) ** 2)
            loss.backward()
            opt.step()
            total += loss.item() * len(b)
        net.eval()
        with torch.no_grad():
            vloss = float(torch.mean((net(Xt[val]) - yt[val]) ** 2))
        history["train"].append(total / len(tr))
        history["val"].append(vloss)
        if vloss < best * (1 - 1e-4):
            best, wait = vloss, 0
            best_state = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
        else:
            wait += 1
        if epoch % 10 == 0 or epoch == 1:
            log(f"  epoch {epoch}: train {history['train'][-1]:.3e} val {vloss:.3e}")
        if wait >= patience:
            log(f"  early stop at epoch {epoch} (best val {best:.3e})")
            break
    net.load_state_dict(best_state)
    weights = [(m.weight.detach().cpu().numpy().astype(np.float64), m.bias.detach().cpu().numpy().astype(np.float64))
               for m in net if isinstance(m, torch.nn.Linear)]
    norm = {"mean": mean, "std": std, "y_scale": y_scale}
    history["device"] = device
    history["best_val"] = best
    return net.cpu(), weights, norm, history


def torch_predict(net, feats: np.ndarray, norm: dict) -> np.ndarray:
    import torch
    with torch.no_grad():
        z = torch.tensor((feats - norm["mean"]) / norm["std"], dtype=torch.float32)
        return feats[:, 0] + net(z).numpy()[:, 0].astype(np.float64) * norm["y_scale"]


def export_onnx(weights, norm: dict, path: Path) -> None:
    """x_r = x(k) + y_scale * MLP((features - mean) / std), as one ONNX graph in float64.

    Double precision throughout (weights trained in float32 are stored exactly), so that a C
    generator computing in double (fmus/DnnGenerator) agrees with onnxruntime to ~1e-12 um.
    Models exported earlier in float32 still load: DnnGenerator.predict feeds the input
    dtype the graph declares."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper
    f64 = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
    inits = [numpy_helper.from_array(f64(norm["mean"])[None], "mean"),
             numpy_helper.from_array(f64(norm["std"])[None], "std"),
             numpy_helper.from_array(f64([norm["y_scale"]]), "y_scale"),
             numpy_helper.from_array(np.array([0], np.int64), "start0"),
             numpy_helper.from_array(np.array([1], np.int64), "end1"),
             numpy_helper.from_array(np.array([1], np.int64), "axis1")]
    nodes = [helper.make_node("Sub", ["features", "mean"], ["centred"]),
             helper.make_node("Div", ["centred", "std"], ["h0"])]
    for i, (W, b) in enumerate(weights):
        inits += [numpy_helper.from_array(f64(W), f"W{i}"), numpy_helper.from_array(f64(b), f"b{i}")]
        out = f"z{i}" if i < len(weights) - 1 else "residual_n"
        nodes.append(helper.make_node("Gemm", [f"h{i}", f"W{i}", f"b{i}"], [out], transB=1))
        if i < len(weights) - 1:
            nodes.append(helper.make_node("Tanh", [out], [f"h{i + 1}"]))
    nodes += [helper.make_node("Mul", ["residual_n", "y_scale"], ["residual"]),
              helper.make_node("Slice", ["features", "start0", "end1", "axis1"], ["x_now"]),
              helper.make_node("Add", ["x_now", "residual"], ["x_r"])]
    graph = helper.make_graph(nodes, "reflearn_dnn_generator",
                              [helper.make_tensor_value_info("features", TensorProto.DOUBLE, ["N", len(norm["mean"])])],
                              [helper.make_tensor_value_info("x_r", TensorProto.DOUBLE, ["N", 1])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="reflearn")
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def load_weights(model_dir: str | Path) -> dict:
    """The torch state dict of a trained model, loaded as data only (weights_only=True):
    a checkpoint that would run code when unpickled is refused."""
    import pickle

    import torch
    path = Path(model_dir) / "weights.pt"
    try:
        return torch.load(path, weights_only=True, map_location="cpu")
    except (pickle.UnpicklingError, RuntimeError, AttributeError, TypeError) as e:
        raise ModelError(f"{path}: refused: not a plain tensor checkpoint ({str(e).splitlines()[0]})") from None


# ---------------- the generator ----------------
class DnnGenerator:
    """x_d -> x_r_off with the exported ONNX model in onnxruntime (Fig. 3)."""

    def __init__(self, model_dir: str | Path):
        import onnx
        import onnxruntime as ort
        self.model_dir = Path(model_dir)
        meta_path = self.model_dir / "model.json"
        onnx_path = self.model_dir / "model.onnx"
        if not meta_path.exists() or not onnx_path.exists():
            raise ModelError(f"{self.model_dir}: no model.json / model.onnx (train it with `reflearn train`)")
        self.meta = json.loads(meta_path.read_text())
        if self.meta.get("format") != FORMAT:
            raise ModelError(f"{meta_path}: format {self.meta.get('format')!r}, expected {FORMAT!r}")
        onnx.checker.check_model(str(onnx_path))      # a model file is data: checked before a session opens
        self.session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
        self.sample_time = float(self.meta["sample_time"])
        declared = self.session.get_inputs()[0].type          # "tensor(double)", or "tensor(float)" for older models
        self.input_dtype = np.float64 if declared == "tensor(double)" else np.float32

    def predict(self, feats: np.ndarray) -> np.ndarray:
        out = self.session.run(["x_r"], {"features": np.asarray(feats).astype(self.input_dtype)})[0]
        return out[:, 0].astype(np.float64)

    def generate(self, t, x_d) -> Command:
        dt = float(t[1] - t[0])
        if abs(dt - self.sample_time) > 1e-12:
            raise ModelError(f"{self.model_dir}: trained at sample time {self.sample_time} s, the plant steps {dt} s")
        return Command(x_r=self.predict(desired_features(x_d, dt)))


class ForwardDnnGenerator(DnnGenerator):
    """Forward-DNN [27]: x_r = x_d for the PID, u_ff from the open-loop inverse model."""

    def generate(self, t, x_d) -> Command:
        return Command(x_r=np.array(x_d, float), u_ff=super().generate(t, x_d).x_r)


# ---------------- caching from a scenario ----------------
def _fmu_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


KINDS = {"inverse": "x_r", "forward": "u_ff"}   # model kind -> the input it learns to produce


def model_key(resolved: dict, plant, kind: str = "inverse") -> dict:
    key = {"kind": kind, "plant_fmu_sha256": _fmu_digest(plant.path), "plant_parameters": plant.parameters,
           "sample_time": plant.step, "dnn": resolved["dnn"]}
    if kind == "inverse":      # keep the keys of models trained before Forward-DNN existed
        del key["kind"]
    return key


def default_model_dir(key: dict) -> Path:
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    return Path("models") / f"{'dnn' if 'kind' not in key else 'fwd'}-{digest}"


def ensure_model(resolved: dict, method: dict, plant, force=False, log=None, kind: str = "inverse") -> Path:
    """The scenario's model folder, trained first when absent; refuses a stale one.

    kind = "inverse": the closed loop's inverse (x -> x_r, the Offline-DNN); kind = "forward":
    the open-loop stage's inverse (x -> u, the Forward-DNN of [27]), trained with the servo
    off (`dnn.open_loop_parameters`)."""
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    if kind == "forward":
        from .master import make_plant
        plant = make_plant(resolved["plant"], {**plant.parameters, **resolved["dnn"]["open_loop_parameters"]})
    key = model_key(resolved, plant, kind)
    model_dir = Path(method["model"]) if method.get("model") else default_model_dir(key)
    meta = model_dir / "model.json"
    if meta.exists() and not force:
        old = json.loads(meta.read_text()).get("key")
        if old == json.loads(json.dumps(key)):
            return model_dir
        changed = [k for k in key if json.loads(json.dumps(key))[k] != (old or {}).get(k)]
        if method.get("reuse_model"):
            log(f"reflearn: using {model_dir} although it was trained on a different {', '.join(changed)} (reuse_model)")
            method["model_mismatch"] = changed
            return model_dir
        raise ModelError(f"{model_dir}: trained on a different {', '.join(changed) or 'setup'}; "
                         f"retrain with `reflearn train SCENARIO --force` or remove the folder")
    return train_model(resolved, plant, model_dir, key, log, KINDS[kind])


def train_model(resolved: dict, plant, model_dir: Path, key: dict, log, drive: str = "x_r") -> Path:
    cfg = resolved["dnn"]
    t0 = time.perf_counter()
    log(f"reflearn: training the DNN into {model_dir} ({len(cfg['train_seeds'])} runs of {cfg['train_duration']} s)")
    data = collect(plant, cfg["train_seeds"], cfg["train_duration"], log, drive=drive)
    return fit_and_save(cfg, data, plant.step, model_dir, key, log, drive, time.perf_counter() - t0)


def fit_and_save(cfg: dict, data: dict, sample_time: float, model_dir: Path, key: dict, log, drive: str = "x_r",
                 collect_seconds: float = 0.0, extra: dict | None = None) -> Path:
    """Train on collected data ({"x": [...], "x_r": [...]}) and write the model folder."""
    t1 = time.perf_counter()
    t0 = t1 - collect_seconds
    net, weights, norm, history = train(data, sample_time, tuple(cfg["hidden"]), cfg["epochs"], cfg["batch_size"],
                                        cfg["learning_rate"], cfg["patience"], cfg["seed"], log=log)
    t2 = time.perf_counter()
    model_dir.mkdir(parents=True, exist_ok=True)
    export_onnx(weights, norm, model_dir / "model.onnx.part")
    (model_dir / "model.onnx.part").replace(model_dir / "model.onnx")
    import torch
    torch.save({k: v for k, v in net.state_dict().items()}, model_dir / "weights.pt")
    np.savez(model_dir / "training_data.npz", seeds=np.array(cfg["train_seeds"]),
             **{f"x_{i}": x for i, x in enumerate(data["x"])}, **{f"x_r_{i}": r for i, r in enumerate(data["x_r"])})
    _plot_loss(history, model_dir / "training_loss.png")
    meta = {"format": FORMAT, "key": key, "sample_time": sample_time, "features": feature_names(),
            "feature_units": ["um", "um/s", "um/s2"] * (LOOKAHEAD + 1), "output": drive,
            "output_unit": "um" if drive == "x_r" else "V",
            "derivative_cutoff_hz": DERIVATIVE_CUTOFF, "lookahead": LOOKAHEAD, "training_data_sha256": data_hash(data),
            "train_seeds": cfg["train_seeds"], "hidden": cfg["hidden"], "epochs_run": len(history["train"]),
            "best_val_loss": history["best_val"], "device": history["device"],
            "seconds": {"collect": t1 - t0, "train": t2 - t1}, **(extra or {})}
    from .results import write_json
    write_json(model_dir / "model.json", meta)
    log(f"reflearn: DNN trained in {t2 - t1:.1f} s ({meta['epochs_run']} epochs, data {t1 - t0:.1f} s)")
    return model_dir


def _plot_loss(history, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.semilogy(history["train"], label="train")
    ax.semilogy(history["val"], label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (normalised)")
    ax.legend()
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def train_from_recordings(resolved: dict, root, force=False, log=None) -> list[Path]:
    """The DNN of each generator = 'dnn' method, trained on the recordings of `reflearn trial excite`'s
    tables in `root` (a stage that exists only as recordings). The model goes to method.model, or to
    ROOT/model; one trained on the same recordings and [dnn] settings is reused."""
    from .trial.session import excitation_data
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    methods = [m for m in resolved["method"] if m["generator"] in ("dnn", "forward_dnn")]
    if any(m["generator"] == "forward_dnn" for m in methods):
        raise ModelError("generator 'forward_dnn' needs open-loop runs with a u_ff input: not from wave-generator "
                         "recordings")
    if not methods:
        raise ModelError("the scenario has no method with generator = 'dnn'")
    t0 = time.perf_counter()
    data, used = excitation_data(resolved, root, log)
    ts = resolved["trial"]["sample_time"]
    key = {"source": "recordings", "recordings_data_sha256": [u["data_sha256"] for u in used], "sample_time": ts,
           "dnn": resolved["dnn"]}
    out = []
    for method in methods:
        model_dir = Path(method["model"]) if method["model"] else Path(root) / "model"
        meta = model_dir / "model.json"
        if meta.exists() and not force:
            old = json.loads(meta.read_text()).get("key")
            if old == json.loads(json.dumps(key)):
                out.append(model_dir)
                continue
            raise ModelError(f"{model_dir}: trained on other recordings or [dnn] settings; retrain with "
                             "`reflearn train SCENARIO --from-recordings DIR --force` or remove the folder")
        log(f"reflearn: training the DNN into {model_dir} from {len(used)} recordings in {root}")
        out.append(fit_and_save(resolved["dnn"], data, ts, model_dir, key, log, "x_r", time.perf_counter() - t0,
                                {"recordings": used}))
    return out


def train_from_scenario(resolved: dict, force=False) -> list[Path]:
    from .master import make_plant
    out = []
    plant = make_plant(resolved["plant"])
    for method in resolved["method"]:
        if method["generator"] in ("dnn", "forward_dnn"):
            p = make_plant(resolved["plant"], method["parameters"]) if method["parameters"] else plant
            kind = "inverse" if method["generator"] == "dnn" else "forward"
            model_dir = ensure_model(resolved, method, p, force=force, kind=kind)
            out.append(model_dir)
            if kind == "inverse":     # the same generator as an FMU, for hosts that are not our master
                from .slave_fmus import build_dnn_generator_fmu
                out.append(build_dnn_generator_fmu(model_dir))
    if not out:
        raise ModelError("the scenario has no method with generator = 'dnn' or 'forward_dnn'")
    return out
