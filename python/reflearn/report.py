"""Plots and report.md of a run folder, in the manner of the paper's Figs. 9-12."""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import QUOTED  # noqa: E402
from .results import (IterationMetrics, RunFolder, RunMetrics, atomic_write_text, safe_name,  # noqa: E402
                      save_figure)

METRICS = (("e_max", "e_max [um]"), ("e_rms", "e_rms [um]"), ("e_raver", "e_raver [%]"))


def _save(fig, path: Path) -> str:
    return f"plots/{save_figure(fig, path).name}"


def final_table(metrics: RunMetrics) -> list[tuple[str, int, IterationMetrics]]:
    """(method, kept iteration, its metrics) of each method that ran an iteration."""
    return [(name, m.kept_iteration(), m.kept()) for name, m in metrics.methods.items() if m.iterations]


def run_axes(metrics: RunMetrics) -> tuple[str, ...]:
    """The axes of a run with several (from its iterations' per-axis metrics); () for one axis."""
    for m in metrics.methods.values():
        if m.iterations and m.iterations[0].axes:
            return tuple(m.iterations[0].axes)
    return ()


def _num(v) -> str:
    return f"{v:.4g}" if v is not None else "n/a"


def markdown_table(metrics: RunMetrics) -> str:
    """The kept iteration of each method; for several axes e_max and e_rms are the contour error's
    (the distance from the desired point), followed by each axis's."""
    axes = run_axes(metrics)
    what = "contour " if axes else ""
    per_axis = "".join(f" e_max {a} | e_rms {a} |" for a in axes)
    lines = [f"| method | iteration | {what}e_max [um] | {what}e_rms [um] | e_raver [%] |{per_axis} status |",
             "|---" * (6 + 2 * len(axes)) + "|"]
    for name, j, m in final_table(metrics):
        status = metrics.methods[name].status
        cells = "".join(f" {_num(m.axes[a].e_max)} | {_num(m.axes[a].e_rms)} |" for a in axes) if m.axes else ""
        lines.append(f"| {name} | {j} | {_num(m.e_max)} | {_num(m.e_rms)} | {_num(m.e_raver)} |{cells} {status} |")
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


def _scan_figures(folder: RunFolder, metrics: RunMetrics, methods: list[str], axes: tuple, plots_dir: Path) -> list:
    """A scan's final iteration: the path in the X-Y plane with a zoom on its first turn-around, and the
    error of each axis and the contour error over time."""
    fig, (ax_xy, ax_zoom) = plt.subplots(1, 2, figsize=(11, 5))
    fig_e, ax_e = plt.subplots(len(axes) + 1, 1, figsize=(9, 2.4 * (len(axes) + 1)), sharex=True)
    a, b = axes[0], axes[1]
    for k, name in enumerate(methods):
        sig = folder.read_iteration(name, metrics.methods[name].kept_iteration())
        t = sig["time"]
        turn = int(np.argmax(sig[f"{a}_d"]))         # the first time the fast axis reaches its far end
        lo, hi = max(turn - len(t) // 80, 0), min(turn + len(t) // 80, len(t))
        for ax, sl in ((ax_xy, slice(None)), (ax_zoom, slice(lo, hi))):
            if k == 0:
                ax.plot(sig[f"{a}_d"][sl], sig[f"{b}_d"][sl], "k-", lw=1.2, label="desired")
            ax.plot(sig[a][sl], sig[b][sl], lw=0.7, label=name)
        errors = [sig[c] - sig[f"{c}_d"] for c in axes]
        for ax, e in zip(ax_e, errors + [np.sqrt(np.sum(np.square(errors), axis=0))]):
            ax.plot(*_envelope(t, e), lw=0.7, label=name)
    for ax, title in ((ax_xy, "path"), (ax_zoom, "zoom on the first turn-around")):
        ax.set_xlabel(f"{a} [um]")
        ax.set_ylabel(f"{b} [um]")
        ax.set_title(title, fontsize=9)
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(fontsize=7)
    for ax, label in zip(ax_e, [f"e_{c} [um]" for c in axes] + ["contour error [um]"]):
        ax.set_ylabel(label)
    ax_e[0].legend(fontsize=7, ncol=3)
    ax_e[-1].set_xlabel("time [s]")
    return [("The scan in the X-Y plane (final iteration) and a zoom", _save(fig, plots_dir / "path_xy.png")),
            ("Tracking error of each axis and contour error over time (final iteration)",
             _save(fig_e, plots_dir / "error.png"))]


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


QUOTED_NOTE = "e_rms_pp, e_max_pp: e_rms and e_max in % of x_d's peak-to-peak"
WINDOW_NOTE = ("; e_rms_window, e_max_window [um]: over the scan window (the middle of each line of a triangle or "
               "sawtooth scan line, away from its turn-arounds and ramps: trajectory.wave.window)")
BAND_NOTE = ("; e_rms_in_band, e_rms_above_band [um]: e_rms below and above the band a learner corrects (its Q's "
             "cutoff, or the RBFNN's error filter's): what learning can still take off, and what it never will")


def _quoted_rows(metrics: RunMetrics, methods: list[str]) -> list[str]:
    """The per-iteration table's rows of the metrics as stage users quote them (metrics.QUOTED), those
    the run's iterations have (none in a run written before them)."""
    rows = []
    for key in QUOTED:
        if any(key in it.quoted for n in methods for it in metrics.methods[n].iterations):
            rows += [f"| {name} {key} | " + " | ".join(_num(it.quoted.get(key)) for it in
                                                       metrics.methods[name].iterations) + " |" for name in methods]
    return rows


def _protocol(root: Path) -> list[str]:
    """A line saying that the plant was never reset (run.reset = false in the run's scenario.json), or none."""
    try:
        run = json.loads((Path(root) / "scenario.json").read_text()).get("run", {})
    except (OSError, ValueError, AttributeError):
        return []
    if run.get("reset", True):
        return []
    back = run.get("return_time", 0.0)
    cycles = run.get("cycles", 1)
    return ["Continuous run: the plant was never reset; each method's iterations ran back to back"
            + (f", with a {back:g} s return move between them" if back else "")
            + (f", each playing its command {cycles} times (the learner saw their mean; e_rms_cycle: the last "
               "cycle's)" if cycles > 1 else "") + ".", ""]


def write_report(root: str | Path) -> Path:
    """report.md with its plots, from a run folder's metrics.json and iteration files."""
    folder = RunFolder(root)
    metrics = folder.read_metrics()
    plots_dir = folder.root / "plots"
    methods = [n for n, m in metrics.methods.items() if m.iterations]
    axes = run_axes(metrics)
    final = [] if not methods else _scan_figures(folder, metrics, methods, axes, plots_dir) if axes else \
        _final_iteration_figures(folder, metrics, methods, plots_dir)
    images = final \
        + _convergence_figure(metrics, methods, plots_dir) + _learning_factor_figure(metrics, methods, plots_dir)
    text = [f"# {metrics.name}", ""]
    if metrics.description:
        text += [metrics.description, ""]
    text += [f"Plant: `{metrics.plant}`, sample time {metrics.step:g} s, "
             f"{metrics.samples} samples per iteration.", ""]
    text += _protocol(folder.root)
    if metrics.noise_floor_rms:
        which = ("the contour error's, from each axis's sensor-noise parameter (" + ", ".join(axes) + ")") \
            if axes else "the plant's sensor-noise parameter"
        text += [f"Sensor-noise floor of e_rms ({which}): {metrics.noise_floor_rms:.4g} um.", ""]
    text += ["## Final iteration of each method", "", markdown_table(metrics), ""]
    for name, m in metrics.methods.items():
        if m.message:
            text.append(f"- {name}: {m.message}")
        if m.start:
            text.append(f"- {name} started from {m.start}")
        if m.convergence:
            c = m.convergence
            q = c.get("q_cutoff_hz")
            q_text = "" if q is None else ", no Q" if not q else \
                f", Q at {q:.0f} Hz{' chosen from the identified loop' if c.get('q_chosen') == 'auto' else ''}"
            if c.get("q_backoffs"):
                q_text += f", lowered from {c['q_backoffs'][0][0]:.0f} Hz where the error above it grew"
            text.append(f"- {name}: predicted to {c['predicted'][:-1]} (max |Q(1 - L G)| {c['max_factor']:.3g} at "
                        f"{c['at_hz']:.0f} Hz, margin {c['margin']:.3g}{q_text})")
    if len(methods) and any(len(metrics.methods[n].iterations) > 1 for n in methods):
        n_max = max(len(metrics.methods[n].iterations) for n in methods)
        text += ["", "## Per iteration" + (" (contour error)" if axes else ""), "", "| method | " + " | ".join(str(j + 1) for j in range(n_max)) + " |"]
        text.append("|---" * (1 + n_max) + "|")
        for key in ("e_rms", "e_max") if axes else ("e_rms",):      # [um]; a scan's: the contour error's
            for name in methods:
                text.append(f"| {name} {key} | " + " | ".join(_num(getattr(it, key)) for it in
                                                               metrics.methods[name].iterations) + " |")
        quoted = [] if axes else _quoted_rows(metrics, methods)
        notes = QUOTED_NOTE + (WINDOW_NOTE if any("_window |" in r for r in quoted) else "") + \
            (BAND_NOTE if any("_band |" in r for r in quoted) else "")
        text += quoted + (["", notes] if quoted else [])
    text.append("")
    for caption, rel in images:
        text += [f"![{caption}]({rel})", ""]
    path = folder.root / "report.md"
    atomic_write_text(path, "\n".join(text))
    return path


__all__ = ["write_report", "markdown_table", "safe_name"]
