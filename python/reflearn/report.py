"""Plots and report.md of a run folder, in the manner of the paper's Figs. 9-12."""
from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .results import (IterationMetrics, RunFolder, RunMetrics, atomic_write_bytes, atomic_write_text,  # noqa: E402
                      safe_name)

METRICS = (("e_max", "e_max [um]"), ("e_rms", "e_rms [um]"), ("e_raver", "e_raver [%]"))


def save_figure(fig, path: Path) -> Path:
    """Write a figure as PNG atomically (results.atomic_write_bytes) and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


def loss_figure(history: dict):
    """Training and validation loss per epoch of a DNN training (reflearn.dnn.train)."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.semilogy(history["train"], label="train")
    ax.semilogy(history["val"], label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (normalised)")
    ax.legend()
    return fig


def _save(fig, path: Path) -> str:
    return f"plots/{save_figure(fig, path).name}"


def final_table(metrics: RunMetrics) -> list[tuple[str, int, IterationMetrics]]:
    """(method, kept iteration, its metrics) of each method that ran an iteration."""
    return [(name, m.kept_iteration(), m.kept()) for name, m in metrics.methods.items() if m.iterations]


def markdown_table(metrics: RunMetrics) -> str:
    lines = ["| method | iteration | e_max [um] | e_rms [um] | e_raver [%] | status |", "|---|---|---|---|---|---|"]
    for name, j, m in final_table(metrics):
        status = metrics.methods[name].status
        e_max, e_rms, e_raver = (f"{v:.4g}" if v is not None else "n/a" for v in (m.e_max, m.e_rms, m.e_raver))
        lines.append(f"| {name} | {j} | {e_max} | {e_rms} | {e_raver} | {status} |")
    return "\n".join(lines)


PLOT_POINTS = 20_000     # points per line in a plot: more cannot be seen at its width, and cost memory


def _envelope(t: np.ndarray, y: np.ndarray, points: int = PLOT_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) thinned to about `points` points for a plot: the min and the max of each block, so
    that every peak a full line would show is still drawn (a 60 s run has 600,000 samples a line)."""
    if len(y) <= points:
        return t, y
    block = -(-len(y) // (points // 2))
    starts = np.arange(0, len(y), block)           # the last block may be shorter
    low, high = np.minimum.reduceat(y, starts), np.maximum.reduceat(y, starts)
    return np.repeat(t[starts], 2), np.column_stack([low, high]).ravel()


def _final_iteration_figures(folder: RunFolder, metrics: RunMetrics, methods: list[str], plots_dir: Path) -> list:
    """Trajectory and zoom (Fig. 9), error over time (Fig. 10 / 11a): the final iteration of each method."""
    images = []
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6))
    fig_e, ax_e = plt.subplots(figsize=(9, 3.5))
    for k, name in enumerate(methods):
        sig = folder.read_iteration(name, metrics.methods[name].kept_iteration())
        t = sig["time"]
        if k == 0:
            ax1.plot(*_envelope(t, sig["x_d"]), "k-", lw=1.2, label="x_d")
        ax1.plot(*_envelope(t, sig["x"]), lw=0.8, label=f"x ({name})")
        ax1.plot(*_envelope(t, sig["x_r"]), "--", lw=0.6, label=f"x_r ({name})")
        ax_e.plot(*_envelope(t, sig["x"] - sig["x_d"]), lw=0.7, label=name)
        lo = int(len(t) * 0.45)
        hi = lo + max(int(len(t) * 0.05), 2)
        if k == 0:
            ax2.plot(t[lo:hi], sig["x_d"][lo:hi], "k-", lw=1.2, label="x_d")
        ax2.plot(t[lo:hi], sig["x"][lo:hi], lw=0.8, label=name)
    ax1.set_ylabel("position [um]")
    ax1.legend(fontsize=7, ncol=3)
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("zoom [um]")
    ax2.legend(fontsize=7)
    images.append(("Trajectories (final iteration) and a zoom", _save(fig, plots_dir / "trajectory.png")))
    ax_e.set_xlabel("time [s]")
    ax_e.set_ylabel("e = x - x_d [um]")
    ax_e.legend(fontsize=7)
    images.append(("Tracking error over time (final iteration)", _save(fig_e, plots_dir / "error.png")))
    return images


def _convergence_figure(metrics: RunMetrics, methods: list[str], plots_dir: Path) -> list:
    """e_max, e_rms, e_raver over iterations (Figs. 11b, 12), where some method ran more than one."""
    images = []
    if any(len(metrics.methods[n].iterations) > 1 for n in methods):
        fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
        fig.subplots_adjust(wspace=0.35)
        for ax, (key, label) in zip(axes, METRICS):
            for name in methods:
                vals = [np.nan if getattr(it, key) is None else getattr(it, key) for it in metrics.methods[name].iterations]
                ax.semilogy(np.arange(1, len(vals) + 1), vals, "o-", ms=3, label=name)
            floor = metrics.noise_floor_rms
            if key == "e_rms" and floor:
                ax.axhline(floor, color="gray", ls=":", label="noise floor")
            ax.set_xlabel("iteration")
            ax.set_ylabel(label)
        axes[0].legend(fontsize=7)
        images.append(("Convergence over iterations (Figs. 11b, 12)", _save(fig, plots_dir / "convergence.png")))
    return images


def _learning_factor_figure(metrics: RunMetrics, methods: list[str], plots_dir: Path) -> list:
    """|Q(1 - L G)| over frequency of each model-based learner (metrics.json `convergence`), with 1."""
    curves = {n: metrics.methods[n].convergence for n in methods if "factor" in
              (metrics.methods[n].convergence or {})}
    if not curves:
        return []
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for name, c in curves.items():
        ax.loglog(c["freqs_hz"], c["factor"], label=f"{name} (margin {c['margin']:.2f})")
    ax.axhline(1.0, color="gray", ls=":")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("|Q(1 - L G)|")
    ax.legend(fontsize=7)
    return [("Predicted convergence from the identified model: |Q(1 - L G)| < 1",
             _save(fig, plots_dir / "learning_factor.png"))]


def write_report(root: str | Path) -> Path:
    """report.md with its plots, from a run folder's metrics.json and iteration files."""
    folder = RunFolder(root)
    metrics = folder.read_metrics()
    plots_dir = folder.root / "plots"
    methods = [n for n, m in metrics.methods.items() if m.iterations]
    images = (_final_iteration_figures(folder, metrics, methods, plots_dir) if methods else []) \
        + _convergence_figure(metrics, methods, plots_dir) + _learning_factor_figure(metrics, methods, plots_dir)
    text = [f"# {metrics.name}", ""]
    if metrics.description:
        text += [metrics.description, ""]
    text += [f"Plant: `{metrics.plant}`, sample time {metrics.step:g} s, "
             f"{metrics.samples} samples per iteration.", ""]
    if metrics.noise_floor_rms:
        text += [f"Sensor-noise floor of e_rms (the noise_rms parameter): {metrics.noise_floor_rms:.4g} um.", ""]
    text += ["## Final iteration of each method", "", markdown_table(metrics), ""]
    for name, m in metrics.methods.items():
        if m.message:
            text.append(f"- {name}: {m.message}")
        if m.convergence:
            c = m.convergence
            text.append(f"- {name}: predicted to {c['predicted'][:-1]} (max |Q(1 - L G)| {c['max_factor']:.3g} at "
                        f"{c['at_hz']:.0f} Hz, margin {c['margin']:.3g})")
    if len(methods) and any(len(metrics.methods[n].iterations) > 1 for n in methods):
        n_max = max(len(metrics.methods[n].iterations) for n in methods)
        text += ["", "## Per iteration", "", "| method | " + " | ".join(str(j + 1) for j in range(n_max)) + " |"]
        text.append("|---" * (1 + n_max) + "|")
        for name in methods:
            text.append(f"| {name} e_rms | " + " | ".join(f"{it.e_rms:.4g}" for it in metrics.methods[name].iterations) + " |")
    text.append("")
    for caption, rel in images:
        text += [f"![{caption}]({rel})", ""]
    path = folder.root / "report.md"
    atomic_write_text(path, "\n".join(text))
    return path


__all__ = ["write_report", "markdown_table", "safe_name"]
