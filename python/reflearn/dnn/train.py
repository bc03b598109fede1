"""Training the DNN in torch: an MLP (tanh) predicting the residual x_r(k) - x(k) from the 27
features, Adam on a one-cycle learning-rate schedule (or, schedule = "constant", a fixed rate
with early stopping), keeping the weights of the epoch with the lowest validation loss. The
paper's Table 2 was not extracted, so the size (3 x 64) is ours, chosen by measurement.

Why one cycle: with a constant rate the validation loss stops improving after about 30 epochs
and early stopping waits `patience` more; the one-cycle schedule (warm-up to the peak rate,
then annealing) reaches the same loss in 12 epochs on the bundled stage (docs/speed.md)."""
from __future__ import annotations

import contextlib

import numpy as np

from .features import DERIVATIVE_CUTOFF, features
from .network import Network, fold_linear


def loss_figure(history: dict):
    """Training and validation loss per epoch of `train` (a matplotlib figure; results.save_figure writes it)."""
    import matplotlib      # deferred: only a training plots
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.semilogy(history["train"], label="train")
    ax.semilogy(history["val"], label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (normalised)")
    ax.legend()
    return fig


def _mlp(torch, n_in: int, hidden):
    layers, width = [], n_in
    for h in hidden:
        layers += [torch.nn.Linear(width, h), torch.nn.Tanh()]
        width = h
    layers.append(torch.nn.Linear(width, 1))
    return torch.nn.Sequential(*layers)


def _epoch(torch, net, opt, Xt, yt, tr_t, batch_size: int, scheduler=None) -> float:
    net.train()
    perm = tr_t[torch.randperm(len(tr_t), device=tr_t.device)]
    total = 0.0
    for i in range(0, len(perm), batch_size):
        b = perm[i:i + batch_size]
        opt.zero_grad()
        loss = torch.mean((net(Xt[b]) - yt[b]) ** 2)
        loss.backward()
        opt.step()
        if scheduler is not None:
            scheduler.step()
        total += loss.item() * len(b)
    return total / len(perm)


@contextlib.contextmanager
def _one_thread(torch):
    """One CPU thread while training: this net's small matrix products gain little from a second
    one, and when anything else shares the cores the threads' spin-waits made training 20-45x
    slower (docs/speed.md)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


RIDGE = 1e-3        # the linear part's ridge, per sample, on the normalised features


def _ridge(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """[w, c]: the ridge-regularised least-squares fit y ~ X w + c. The 27 features are nearly collinear
    (x, x', x'' at 9 neighbouring samples): plain least squares puts huge opposite weights on them, which
    the small differences between the measured features it was fitted on and a desired trajectory's
    (dnn.features) then amplify (a 100 Hz sine's first trial 19 um, against 0.2 um for the linear inverse)."""
    Xc, yc = X - X.mean(0), y - y.mean()
    w = np.linalg.solve(Xc.T @ Xc + RIDGE * len(X) * np.eye(X.shape[1]), Xc.T @ yc)
    return np.r_[w, y.mean() - X.mean(0) @ w]


def _linear_part(Xn: np.ndarray, yn: np.ndarray, tr: np.ndarray, log) -> tuple[np.ndarray, float, np.ndarray]:
    """([w, c], the RMS of what it leaves on the training rows `tr`, what it leaves rescaled to unit
    variance) of the normalised residual yn: train() then fits the MLP to what is left and folds the linear
    part into the network (network.fold_linear), whose form stays the same. Over a wide band most of the residual is the loop's
    linear inverse: an MLP alone leaves about 6 % of it (a 300 Hz family's first trials 2-4x the identified
    linear inverse's on sines), which the least-squares part takes exactly."""
    lin = _ridge(Xn[tr], yn[tr])
    rest = yn - (Xn @ lin[:-1] + lin[-1])
    rem_scale = float(np.std(rest[tr]) + 1e-12)
    log(f"  linear part: {100 * rem_scale:.1f} % of the residual's RMS left for the MLP")
    return lin, rem_scale, rest / rem_scale


def train(data: dict, sample_time: float, hidden=(64, 64, 64), epochs=300, batch_size=1024, learning_rate=1e-3,
          patience=30, seed=0, stride=2, schedule="one_cycle", log=print, linear: bool = False,
          derivative_cutoff: float = DERIVATIVE_CUTOFF, lags=()):
    """Fit the MLP to data from dnn.data.collect; returns (torch net, Network, history).

    schedule "one_cycle": `epochs` is the length of the schedule, `learning_rate` its peak;
    "constant": Adam at `learning_rate` for at most `epochs`. Both stop after `patience` epochs
    without a better validation loss. derivative_cutoff: where the measured x is smoothed for its
    derivatives (dnn.features). linear: the residual's linear part first (_linear_part). lags: the
    features' history [samples] (dnn.features.history_columns; none: the paper's 27 features)."""
    import torch       # deferred: torch is needed only while training (inference is onnxruntime)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    X = np.concatenate([features(x, sample_time, derivative_cutoff, lags)[::stride] for x in data["x"]])
    y = np.concatenate([(r - x)[::stride] for x, r in zip(data["x"], data["x_r"])])
    mean, std = X.mean(0), X.std(0) + 1e-12
    y_scale = float(np.std(y) + 1e-12)
    order = rng.permutation(len(X))
    n_val = max(1, len(X) // 5)
    val, tr = order[:n_val], order[n_val:]
    device = "cuda" if torch.cuda.is_available() else "cpu"
    Xn, yn = (X - mean) / std, y / y_scale
    lin, rem_scale, yn = _linear_part(Xn, yn, tr, log) if linear else (None, 1.0, yn)
    Xt = torch.tensor(Xn, dtype=torch.float32, device=device)
    yt = torch.tensor(yn, dtype=torch.float32, device=device)[:, None]
    net = _mlp(torch, X.shape[1], hidden).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=learning_rate)
    steps = -(-len(tr) // batch_size)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=learning_rate, total_steps=epochs * steps) \
        if schedule == "one_cycle" else None
    best, best_state, wait, history = float("inf"), None, 0, {"train": [], "val": []}
    tr_t, val_t = torch.tensor(tr, device=device), torch.tensor(val, device=device)
    with _one_thread(torch):
        for epoch in range(1, epochs + 1):
            history["train"].append(_epoch(torch, net, opt, Xt, yt, tr_t, batch_size, scheduler))
            net.eval()
            with torch.no_grad():
                vloss = float(torch.mean((net(Xt[val_t]) - yt[val_t]) ** 2))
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
    layers = [(m.weight.detach().cpu().numpy().astype(np.float64), m.bias.detach().cpu().numpy().astype(np.float64))
              for m in net if isinstance(m, torch.nn.Linear)]
    history["device"] = device
    history["best_val"] = best * rem_scale ** 2          # in the residual's units either way
    if lin is not None:
        W, b = layers[-1]
        layers = fold_linear(layers[:-1] + [(W * rem_scale, b * rem_scale)], lin[:-1], float(lin[-1]))
    return net.cpu(), Network(sample_time, mean, std, y_scale, layers, tuple(int(v) for v in lags)), history
