"""Sweeps: one scenario run many times over a grid or a seeded sample of overrides, on Dask.

    reflearn sweep SCENARIO --grid KEY=V1,V2,... [--random KEY=DIST ...] [--samples N] [--seed S]
                   [--set KEY=VALUE ...] [--workers W | --scheduler tcp://HOST:PORT] [--out DIR]

Keys are the scenario keys that `--set` takes (reflearn.scenario.set_override), e.g.
`plant.parameters.k`, `method.learner_options.K`, `trajectory.seed`. Grid values are TOML
values (a bare word is a string) and contain no commas. Random distributions are data,
parsed, never evaluated (DISTRIBUTIONS below):

    uniform(a,b)  loguniform(a,b)  normal(mu,sigma)  randint(a,b) (a..b inclusive)  choice(v1,v2,...)

Cases: every grid point (the product of the --grid lists) with each of N random samples
(N = --samples, default 10 when --random is given; drawn once from numpy's
default_rng(--seed), so the same command gives the same cases). A case id is the first
12 hex digits of the sha256 of its override list (--set ones first), so it is stable
across re-runs and machines.

Each case is one independent `run_scenario` in a Dask task, in its own run folder
OUT/cases/<id>/. A case that raises is reported with its error and does not stop the
others. Re-running the same command skips every case whose folder holds a finished run of
the same resolved scenario (every method present in metrics.json with a status other than
"running", and report.md) and runs the rest: a case lost with a dead worker runs again.

Engine: dask.distributed. Default: a LocalCluster on this machine, one process per worker,
one thread each, W = --workers or the number of usable cores. `--scheduler ADDRESS` sends
the same tasks to an existing cluster (`dask scheduler`, `dask worker ADDRESS --nthreads 1`).
Cases ship by path: the scenario, the sweep's output folder, FMU paths and DNN model folders
must be on storage that every worker sees under the same path, and every worker runs the
same reflearn installation. Bundled FMUs (`bundled:NAME`) are built by `reflearn build`,
which a first task runs once on one worker before the cases fan out; on machines that do
not share the checkout, run `reflearn build` on each. The same task trains every DNN model
that a method names with `model = "path"` and that does not exist yet, on the scenario
without the swept overrides (the nominal plant): a robustness sweep trains once and reuses
the model with `reuse_model = true`. Methods without a `model` path train their own
per-plant model inside each case.

A worker that dies takes the case it was running with it. The LocalCluster (and the
scheduler of the tests) runs with `allowed-failures = 0` and `worker-saturation = 1.0`:
such a case is reported (KilledWorker), the others go on, and re-running completes it. On
a scheduler with Dask's default (3 retries) the case is retried on another worker instead.

Output, in OUT (default results/sweep_<run.name>):
  cases/<id>/       one run folder per case (reflearn.results)
  sweep.csv         one row per case and method: case, the varied keys, method, status,
                    final_iteration, iterations, e_max [um], e_rms [um], e_raver [%] of the kept
                    iteration, error (the case's exception), message (the method's note)
  sweep.parquet     the same table, when pyarrow is installed
  sweep.json        the sweep's command: scenario, overrides of every case, last error
  plots/spread.png  final e_rms against each varied key, one colour per method
  plots/convergence.png  median and min-max / quartile bands of e_rms over iterations
  report.md         the spread per method and per value of each varied key, failed cases, plots
"""
from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import re
import sys
import time
import tomllib
import uuid
from pathlib import Path

import numpy as np

from .. import registry, scenario
from ..results import save_figure as _save
from ..results import RunMetrics, atomic_output, atomic_write_text, read_metrics, write_json
from ..scenario import ScenarioError
from ..dnn.store import axis_model_keys, model_key
from ..fmi import build as fmubuild
from ..master import run_scenario
from ..wiring import make_plant, prepare as prepare_method

MAX_CASES = 100_000     # cases of one sweep (each a run folder)
COLUMNS = ("case", "method", "status", "final_iteration", "iterations", "e_max", "e_rms", "e_raver", "error", "message")
METRICS = (("e_max", "um"), ("e_rms", "um"), ("e_raver", "%"))


# ---------------- the cases ----------------
def toml_literal(value) -> str:
    """A Python scalar as the TOML value that set_override reads back to the same value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return json.dumps(str(value))


def parse_value(raw: str):
    """A command-line value: a TOML value, else the text itself as a string."""
    raw = raw.strip()
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _key_and_rest(spec: str, option: str) -> tuple[str, str]:
    if "=" not in spec or not spec.split("=", 1)[0].strip():
        raise ScenarioError(option, spec, "expected KEY=...")
    key, rest = spec.split("=", 1)
    return key.strip(), rest.strip()


def parse_grid(spec: str) -> tuple[str, list]:
    """`key=v1,v2,...` -> (key, [values])."""
    key, rest = _key_and_rest(spec, "--grid")
    values = [parse_value(v) for v in rest.split(",") if v.strip()]
    if not values:
        raise ScenarioError("--grid", spec, "expected KEY=V1,V2,...")
    return key, values


def _uniform(rng, a, b):
    return float(rng.uniform(a, b))


def _loguniform(rng, a, b):
    if a <= 0 or b <= 0:
        raise ValueError("loguniform needs a, b > 0")
    return float(np.exp(rng.uniform(np.log(a), np.log(b))))


def _normal(rng, mu, sigma):
    return float(rng.normal(mu, sigma))


def _randint(rng, a, b):
    if int(a) != a or int(b) != b or b < a:
        raise ValueError("randint needs integers a <= b")
    return int(rng.integers(int(a), int(b) + 1))


def _choice(rng, *values):
    return values[int(rng.integers(len(values)))]


# name -> (number of arguments, None = one or more of any type; numeric arguments?; draw)
DISTRIBUTIONS = {"uniform": (2, True, _uniform), "loguniform": (2, True, _loguniform),
                 "normal": (2, True, _normal), "randint": (2, True, _randint), "choice": (None, False, _choice)}


def parse_random(spec: str) -> tuple[str, str, tuple]:
    """`key=dist(a,b,...)` -> (key, dist name, arguments), checked against DISTRIBUTIONS."""
    key, rest = _key_and_rest(spec, "--random")
    m = re.fullmatch(r"(\w+)\((.*)\)", rest)
    if not m or m.group(1) not in DISTRIBUTIONS:
        raise ScenarioError("--random", spec, f"expected KEY=DIST(ARGS), DIST one of {', '.join(DISTRIBUTIONS)}")
    name, args = m.group(1), tuple(parse_value(a) for a in m.group(2).split(",") if a.strip())
    n, numeric, draw = DISTRIBUTIONS[name]
    if (n is not None and len(args) != n) or not args:
        raise ScenarioError("--random", spec, f"{name} takes {n or 'one or more'} arguments, got {len(args)}")
    if numeric and any(isinstance(a, bool) or not isinstance(a, (int, float)) or not np.isfinite(a) for a in args):
        raise ScenarioError("--random", spec, f"{name} takes finite numbers")
    try:
        draw(np.random.default_rng(0), *args)
    except (ValueError, OverflowError) as e:
        raise ScenarioError("--random", spec, str(e)) from None
    return key, name, args


def case_id(overrides: list[str]) -> str:
    return hashlib.sha256("\n".join(overrides).encode()).hexdigest()[:12]


def expand(grid: list[str] = (), random: list[str] = (), samples: int | None = None, seed: int = 0,
           base: list[str] = ()) -> list[dict]:
    """The cases: [{"id", "overrides" (base + varied), "varied" {key: value}}], duplicates dropped."""
    axes = [parse_grid(g) for g in grid]
    dists = [parse_random(r) for r in random]
    n = (samples if samples is not None else 10) if dists else 1
    if n < 1:
        raise ScenarioError("--samples", str(n), "must be at least 1")
    total = n * math.prod(len(vals) for _, vals in axes)
    if total > MAX_CASES:        # checked before drawing: --samples 1e8 ran on without bound
        raise ScenarioError("--samples", str(n), f"{total} cases (samples x grid points), more than the {MAX_CASES} "
                            "a sweep runs")
    rng = np.random.default_rng(seed)
    draws = [{key: DISTRIBUTIONS[name][2](rng, *args) for key, name, args in dists} for _ in range(n)]
    cases, seen = [], set()
    for point in itertools.product(*[[(k, v) for v in vals] for k, vals in axes]):
        for draw in draws:
            varied = {**dict(point), **draw}
            overrides = list(base) + [f"{k}={toml_literal(v)}" for k, v in varied.items()]
            cid = case_id(overrides)
            if cid not in seen:
                seen.add(cid)
                cases.append({"id": cid, "overrides": overrides, "varied": varied})
    return cases


# ---------------- running one case (a Dask task) ----------------
def _resolve(scenario_path: str, overrides: list[str], case_dir: str) -> scenario.Scenario:
    return scenario.load(scenario_path, [*overrides, f"run.out={json.dumps(str(case_dir))}"])


def is_finished(case_dir: str | Path, resolved: scenario.Scenario) -> bool:
    """Does case_dir hold a finished run of exactly this resolved scenario?"""
    case_dir = Path(case_dir)
    try:
        metrics = read_metrics(case_dir)
    except (OSError, ValueError):
        return False
    entries = metrics.methods
    return (metrics.scenario_sha256 == resolved.digest() and (case_dir / "report.md").exists()
            and all(m.name in entries and entries[m.name].status != "running" for m in resolved.methods))


def run_case(scenario_path: str, overrides: list[str], case_dir: str) -> dict:
    """One case: run the scenario with these overrides into case_dir; never raises.

    Returns {"error": "" or "Type: message", "skipped": bool, "seconds": wall time [s], "worker": host:pid}.
    Skips a case that is already finished (Dask may recompute a task whose worker died)."""
    t0 = time.perf_counter()
    out = {"error": "", "skipped": False, "worker": f"{os.uname().nodename}:{os.getpid()}"}
    try:
        resolved = _resolve(scenario_path, overrides, case_dir)
        if is_finished(case_dir, resolved):
            out["skipped"] = True
        else:
            run_scenario(resolved, file=scenario_path, quiet=True)
        failed = {n: e.message for n, e in read_metrics(case_dir).methods.items() if e.status == "failed"}
        if failed and len(failed) == len(resolved.methods):     # nothing of the case ran: it failed
            out["error"] = "every method failed: " + "; ".join(f"{n}: {m}" for n, m in failed.items())
    except Exception as e:  # noqa: BLE001 - a failing case is data, not a failed sweep
        out["error"] = f"{type(e).__name__}: {e}"
    out["seconds"] = time.perf_counter() - t0
    return out


def prepare(scenario_path: str, base: list[str]) -> list[str]:
    """Before the fan-out, on one worker: build the bundled FMUs and train every DNN model
    that a method names by path and that does not exist yet, on the unswept scenario.
    Returns what it did, one line each (a model trained on another setup is a warning)."""
    fmubuild.build_all(log=lambda *_: None)
    resolved = scenario.load(scenario_path, list(base))
    notes = []
    for method in resolved.methods:
        kinds = registry.generator(method.generator).prepared_kinds()
        if not {"inverse", "forward"} & set(kinds) or not method.model:
            continue
        plant = make_plant(resolved.plant, method.parameters, file=scenario_path, axes=resolved.axes)
        if resolved.axes.multi:         # a scan: a model per axis in method.model/x, /y
            folder, keys = axis_model_keys(resolved, method, plant, resolved.axes)
            metas = [folder / a / "model.json" for a in resolved.axes.names]
            if not all(m.exists() for m in metas):
                prepare_method(method, resolved, plant, file=scenario_path, learner=False, log=lambda *_: None)
                notes.append(f"trained {method.model} (a model per axis) on the unswept scenario")
            elif any(json.loads(m.read_text()).get("key") != k for m, k in zip(metas, keys)):
                notes.append(f"warning: {method.model} was not trained on the unswept scenario; the cases use it "
                             "as it is (remove it to retrain)")
            plant.close()
            continue
        meta = Path(method.model) / "model.json"
        if not meta.exists():
            prepare_method(method, resolved, plant, file=scenario_path, learner=False, log=lambda *_: None)
            notes.append(f"trained {method.model} on the unswept scenario")
        elif "inverse" in kinds and json.loads(meta.read_text()).get("key") != json.loads(
                json.dumps(model_key(resolved.dnn, plant))):
            notes.append(f"warning: {method.model} was not trained on the unswept scenario; the cases use it "
                         "as it is (remove it to retrain)")
        plant.close()
    return list(dict.fromkeys(notes))


# ---------------- the engine ----------------
def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _client(workers: int | None, scheduler: str | None, n_cases: int):
    import dask      # deferred, like pyarrow and matplotlib below: only sweeps need them
    from distributed import Client, LocalCluster
    if scheduler:
        return Client(scheduler, timeout="30s"), None
    # non-daemonic workers: an isolated vendor plant (reflearn.fmi.isolation) starts a child process
    with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                          "distributed.scheduler.worker-saturation": 1.0,
                          "distributed.worker.daemon": False}):
        cluster = LocalCluster(n_workers=max(1, min(workers or usable_cores(), n_cases)), threads_per_worker=1,
                               processes=True, host="127.0.0.1", dashboard_address=None)
    return Client(cluster), cluster


def run_sweep(scenario_path, grid=(), random=(), samples=None, seed=0, base=(), workers=None, scheduler=None,
              out=None, log=None) -> dict:
    """Run every case not finished yet, then aggregate. Returns {"out", "cases", "ran", "skipped",
    "failed" (ids), "rows" (the table), "paths"}."""
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    scenario_path = str(Path(scenario_path).resolve())
    base = list(base)
    nominal = scenario.load(scenario_path, base)            # checks the file and the --set keys
    out = Path(out or Path("results") / f"sweep_{nominal.run.name}").resolve()
    cases = expand(grid, random, samples, seed, base)
    for c in cases:
        c["dir"] = str(out / "cases" / c["id"])
    todo = []
    for c in cases:
        try:
            done = is_finished(c["dir"], _resolve(scenario_path, c["overrides"], c["dir"]))
        except ScenarioError:
            done = False                                        # the task reports the error
        if not done:
            todo.append(c)
    pending = {c["id"] for c in todo}
    results = {c["id"]: {"error": "", "skipped": True} for c in cases if c["id"] not in pending}
    log(f"reflearn sweep: {len(cases)} cases, {len(results)} already finished, {len(todo)} to run")
    if todo:
        from distributed import as_completed
        client, cluster = _client(workers, scheduler, len(todo))
        try:
            log(f"reflearn sweep: scheduler {client.scheduler.address}, "
                f"{len(client.nthreads())} workers")
            for note in client.submit(prepare, scenario_path, base, pure=False).result():
                log(f"reflearn sweep: {note}")
            token = uuid.uuid4().hex[:6]
            futures = {client.submit(run_case, scenario_path, c["overrides"], c["dir"],
                                     key=f"reflearn-case-{c['id']}-{token}"): c for c in todo}
            for k, fut in enumerate(as_completed(futures), 1):
                c = futures[fut]
                try:
                    res = fut.result()
                except Exception as e:  # noqa: BLE001 - e.g. KilledWorker: its worker died
                    res = {"error": f"{type(e).__name__}: {e}", "skipped": False}
                fut.release()                                   # a dead worker's results are not recomputed
                results[c["id"]] = res
                log(f"  [{k}/{len(todo)}] {c['id']} {' '.join(c['overrides'][len(base):])}: "
                    + (res["error"] or f"done in {res.get('seconds', 0):.1f} s"))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    rows, histories = aggregate(cases, results)
    write_json(out / "sweep.json", {"scenario": scenario_path, "base_overrides": base, "grid": list(grid),
                                    "random": list(random), "samples": samples, "seed": seed,
                                    "cases": [{"id": c["id"], "overrides": c["overrides"],
                                               "error": results[c["id"]]["error"]} for c in cases]})
    paths = write_table(rows, out)
    paths += write_plots(rows, histories, [k for k in cases[0]["varied"]], out)
    paths.append(write_summary(rows, cases, out, nominal.run.name))
    return {"out": out, "cases": cases, "rows": rows, "paths": paths,
            "ran": [c["id"] for c in todo if not results[c["id"]].get("skipped")],
            "skipped": [i for i, r in results.items() if r.get("skipped")],
            "failed": [i for i, r in results.items() if r["error"]]}


# ---------------- aggregation ----------------
def aggregate(cases: list[dict], results: dict) -> tuple[list[dict], dict]:
    """The table (one row per case and method) and {method: [e_rms per iteration of each case]}."""
    rows, histories = [], {}
    for c in cases:
        error = results[c["id"]]["error"]
        try:
            metrics = read_metrics(c["dir"])
        except (OSError, ValueError):
            metrics = RunMetrics()
        head = {"case": c["id"], **c["varied"]}
        if not metrics.methods:
            rows.append({**head, "method": "", "status": "error", "error": error})
        for name, entry in metrics.methods.items():
            row = {**head, "method": name, "status": entry.status, "iterations": len(entry.iterations),
                   "error": error, "message": entry.message or ""}
            if entry.iterations:
                kept = entry.kept()
                row.update(final_iteration=entry.kept_iteration(), **{k: getattr(kept, k) for k, _ in METRICS})
                histories.setdefault(name, []).append([it.e_rms for it in entry.iterations])
            rows.append(row)
    return rows, histories


def _columns(rows: list[dict]) -> list[str]:
    varied = [k for r in rows for k in r if k not in COLUMNS]
    return ["case"] + list(dict.fromkeys(varied)) + list(COLUMNS[1:])


def write_table(rows: list[dict], out: Path) -> list[Path]:
    """sweep.csv (floats written exactly, repr) and sweep.parquet when pyarrow is there."""
    cols = _columns(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r.get(c) is None else repr(r[c]) if isinstance(r.get(c), float) else r[c] for c in cols])
    atomic_write_text(out / "sweep.csv", buf.getvalue())
    paths = [out / "sweep.csv"]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return paths
    data = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        if all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in vals):
            data[c] = pa.array([None if v is None else float(v) if c not in ("final_iteration", "iterations")
                                else int(v) for v in vals])
        else:
            data[c] = pa.array(["" if v is None else str(v) for v in vals])
    with atomic_output(out / "sweep.parquet") as tmp:
        pq.write_table(pa.table(data), tmp)
    return paths + [out / "sweep.parquet"]


def _methods(rows):
    return list(dict.fromkeys(r["method"] for r in rows if r.get("e_rms") is not None))


def write_plots(rows: list[dict], histories: dict, keys: list[str], out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    paths = []
    methods = _methods(rows)
    if not methods:
        return paths
    colours = {m: f"C{i}" for i, m in enumerate(methods)}
    if keys:
        fig, axes = plt.subplots(1, len(keys), figsize=(3.6 * len(keys) + 0.6, 3.6), squeeze=False,
                                 sharey=True)
        for ax, key in zip(axes[0], keys):
            values = list(dict.fromkeys(r[key] for r in rows if key in r))
            numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
            pos = (lambda v: v) if numeric else (lambda v: values.index(v))
            for i, m in enumerate(methods):
                pts = [(pos(r[key]), r["e_rms"]) for r in rows if r["method"] == m and r.get("e_rms") is not None]
                x, y = np.array(pts).T
                spread = (np.ptp(x) or 1.0) * 0.012
                ax.semilogy(x + (i - (len(methods) - 1) / 2) * spread, y, "o", ms=3.5, alpha=0.7,
                            color=colours[m], label=m)
            if not numeric:
                ax.set_xticks(range(len(values)), [str(v) for v in values])
            ax.set_xlabel(key)
            ax.grid(True, which="both", alpha=0.3)
        axes[0][0].set_ylabel("final e_rms [um]")
        axes[0][0].legend(fontsize=7)
        paths.append(_save(fig, out / "plots" / "spread.png"))
    fig, ax = plt.subplots(figsize=(7, 4))
    for m in methods:
        runs = histories.get(m, [])
        n = max(len(h) for h in runs)
        it = np.arange(1, n + 1)
        per = [np.array([h[j] for h in runs if len(h) > j]) for j in range(n)]
        q = np.array([np.percentile(v, [0, 25, 50, 75, 100]) for v in per])
        if n == 1:
            ax.errorbar(it, q[:, 2], yerr=[q[:, 2] - q[:, 0], q[:, 4] - q[:, 2]], fmt="s", color=colours[m],
                        capsize=4, label=f"{m} (min-median-max)")
            continue
        ax.semilogy(it, q[:, 2], "o-", ms=3, color=colours[m], label=f"{m} (median)")
        ax.fill_between(it, q[:, 0], q[:, 4], color=colours[m], alpha=0.15)
        ax.fill_between(it, q[:, 1], q[:, 3], color=colours[m], alpha=0.3)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("e_rms [um]")
    ax.set_title(f"spread over {max(len(v) for v in histories.values())} cases: median, quartiles, min-max",
                 fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    paths.append(_save(fig, out / "plots" / "convergence.png"))
    return paths


def _spread(vals) -> str:
    return f"{np.median(vals):.4g} [{np.min(vals):.4g}, {np.max(vals):.4g}]" if len(vals) else "-"


def summary_markdown(rows: list[dict], cases: list[dict]) -> str:
    """Markdown: the spread of the final metrics per method and per value of each varied key."""
    methods = _methods(rows)
    failed = {r["case"]: r["error"] for r in rows if r.get("error")}
    lines = [f"{len(cases)} cases, {len(cases) - len(failed)} finished, {len(failed)} failed. "
             "Cells: median [min, max] over the cases.", "",
             "| method | cases | e_max [um] | e_rms [um] | e_raver [%] | statuses |", "|---|---|---|---|---|---|"]
    for m in methods:
        mine = [r for r in rows if r["method"] == m and r.get("e_rms") is not None]
        statuses = ", ".join(f"{s} {n}" for s, n in sorted(
            {s: sum(r["status"] == s for r in mine) for s in {r["status"] for r in mine}}.items()))
        lines.append(f"| {m} | {len(mine)} | " + " | ".join(_spread([r[k] for r in mine]) for k, _ in METRICS)
                     + f" | {statuses} |")
    for key in (cases[0]["varied"] if cases else {}):
        lines += ["", f"Final e_rms [um] by `{key}`:", "", "| " + key + " | " + " | ".join(methods) + " |",
                  "|---" * (len(methods) + 1) + "|"]
        for v in dict.fromkeys(c["varied"][key] for c in cases):
            lines.append(f"| {v:.6g} | " if isinstance(v, float) else f"| {v} | ")
            lines[-1] += " | ".join(_spread([r["e_rms"] for r in rows if r["method"] == m and r.get(key) == v
                                             and r.get("e_rms") is not None]) for m in methods) + " |"
    if failed:
        lines += ["", "Failed cases:", ""] + [f"- `{cid}`: {err}" for cid, err in failed.items()]
    return "\n".join(lines) + "\n"


def write_summary(rows: list[dict], cases: list[dict], out: Path, name: str) -> Path:
    text = [f"# Sweep of {name}", "", summary_markdown(rows, cases)]
    for png in ("spread", "convergence"):
        if (out / "plots" / f"{png}.png").exists():
            text += [f"![{png}](plots/{png}.png)", ""]
    atomic_write_text(out / "report.md", "\n".join(text))
    return out / "report.md"


# ---------------- command line ----------------
def command(args) -> int:
    """Run the sweep of parsed arguments; prints the summary. Exit status 1 if a case failed."""
    res = run_sweep(args.scenario, args.grid, args.random, args.samples, args.seed, args.set,
                    args.workers, args.scheduler, args.out)
    print(summary_markdown(res["rows"], res["cases"]))
    for p in res["paths"]:
        print(p)
    return 1 if res["failed"] else 0
