"""The task table: one scenario's methods run on many tasks and stages, and the table of docs/tasks.md.

    reflearn tasks TABLE.toml [--out DIR] [--doc FILE] [--workers W] [--only TASK]

TABLE.toml is a scenario (its [run], [plant], [dnn], [[method]] ...: scenarios/README.md) with three more
tables, read here and taken off before the scenario is parsed:

    [table]
    first = ["PID", "Offline-DNN"]          # methods shown by their first trial's e_rms
    learning = ["Online-RBFNN", "Hybrid"]   # methods shown at the trials below
    trials = [3, 5, 10]
    target = "Hybrid"                       # the method (or list of them) whose trials to 2x the noise floor
    from_other_tasks = ["Runs-DNN"]         # DNN methods trained with the runs of the row's other tasks added
    from_source = ["Source-DNN"]            # DNN methods trained with the run of the row's source task added
    [[task]]                                # one row: a name and the scenario's [trajectory] for it
    name = "sine 100 Hz"
    trajectory = { kind = "sine", wave = { frequency = 100.0, amplitude = 10.0, periods = 20 } }
    [[task]]                                # a changed task: its methods with generator = "reference" start
    name = "sine 150 Hz"                    # from what the source task's run learnt (reflearn.transfer)
    source = "sine 100 Hz"
    trajectory = { kind = "sine", wave = { frequency = 150.0, amplitude = 10.0, periods = 20 } }
    [[stage]]                               # one table per stage: a name and --set assignments
    name = "PiezoStage, Ki = 3000"
    set = ["plant.parameters.Ki=3000"]

Each task on each stage is one run (reflearn.master.run_scenario) in OUT/<stage>/<task>/; a run folder that
holds a finished run of the same resolved scenario is kept (tools.sweep.is_finished), so re-running the
command runs only what is missing. A task with a `source` runs after the tasks without, its methods with
generator = "reference", "dnn_reference" or "best_start" given generator_options.source = the source task's run
folder on the same stage (a task without one runs without those methods), and its methods of [table] from_source
(methods with a DNN) given that folder in generator_options.from_runs: their DNN is trained with what the source's
learners converged to added (left out of the tasks without a source too). The methods of [table] from_other_tasks
(generator = "dnn") are trained with the runs of every other task without a source on the same stage added
([dnn] from_runs: reflearn.experience), so each row is held out from its own; they run last, in
OUT/<stage>/<task> + others/, from the other tasks' runs without them. A stage's first task runs alone (it trains
the DNN and identifies the plant that the stage's other tasks reuse); the others run in W processes (default: the
usable cores).
OUT/tasks.md holds one table per stage (e_rms in nm) with the command; --doc FILE writes it there too.
"""
from __future__ import annotations

import copy
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from .. import registry, scenario
from ..results import RunFolder, atomic_write_text, safe_name
from ..scenario import ScenarioError
from .sweep import is_finished, usable_cores


def read_table(path: str | Path) -> tuple[dict, dict, list[dict], list[dict]]:
    """(the scenario's raw data, [table], tasks, stages) of a task-table file, checked."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ScenarioError(path, "(file)", f"cannot read it ({e})") from None
    table, tasks = data.pop("table", None), data.pop("task", None)
    stages = data.pop("stage", None) or [{"name": "scenario's plant", "set": []}]
    if not isinstance(table, dict):
        raise ScenarioError(path, "table", "a [table] with first, learning, trials and target is required")
    if not isinstance(tasks, list) or not tasks:
        raise ScenarioError(path, "task", "at least one [[task]] (name, trajectory) is required")
    methods = {m.get("name") for m in data.get("method", [])}
    for key in ("first", "learning"):
        unknown = [n for n in table.get(key, []) if n not in methods]
        if unknown:
            raise ScenarioError(path, f"table.{key}", f"no method named {', '.join(map(repr, unknown))}")
    targets = targets_of(table)
    if not targets or any(t not in methods for t in targets):
        raise ScenarioError(path, "table.target", f"no method named {', '.join(map(repr, targets or ['']))}")
    plain = {t.get("name") for t in tasks if "source" not in t}
    others = table.get("from_other_tasks", [])
    dnn = {m.get("name") for m in data.get("method", []) if m.get("generator") == "dnn"}
    if not isinstance(others, list) or any(n not in dnn for n in others):
        raise ScenarioError(path, "table.from_other_tasks", f"expected a list of methods with generator = 'dnn', "
                            f"got {others!r}")
    with_dnn = {m.get("name") for m in data.get("method", []) if m.get("generator") in registry.GENERATORS
                and "inverse" in registry.generator(m["generator"]).prepared_kinds()}
    from_source = table.get("from_source", [])
    if not isinstance(from_source, list) or any(n not in with_dnn for n in from_source):
        raise ScenarioError(path, "table.from_source", f"expected a list of methods with a DNN (generator = 'dnn', "
                            f"'dnn_reference', 'best_start'), got {from_source!r}")
    for i, t in enumerate(tasks):
        if not isinstance(t.get("name"), str) or not isinstance(t.get("trajectory"), dict):
            raise ScenarioError(path, f"task[{i}]", "needs a name and a trajectory table")
        if "source" in t and t["source"] not in plain:
            raise ScenarioError(path, f"task[{i}].source", f"{t['source']!r}: no task of that name without a "
                                "source of its own")
    for i, s in enumerate(stages):
        if not isinstance(s.get("name"), str) or not all(isinstance(a, str) for a in s.get("set", [])):
            raise ScenarioError(path, f"stage[{i}]", "needs a name and a list of --set assignments")
    return data, table, tasks, stages


def targets_of(table: dict) -> list:
    """[table] target as a list of method names."""
    target = table.get("target")
    return list(target) if isinstance(target, list) else [target] if target else []


OTHERS = " + others"       # the suffix of a row's folder of the from_other_tasks methods


def _folder(out: Path, stage: dict, task_name: str) -> Path:
    return out / safe_name(stage["name"]) / safe_name(task_name)


def case(path: Path, data: dict, task: dict, stage: dict, out: Path, trained=(), others: list | None = None,
         label: str = OTHERS, from_source=()) -> tuple[scenario.Scenario, Path]:
    """The resolved scenario of one task on one stage, and its run folder: without the methods `trained` ([table]
    from_other_tasks), or, with `others` (the names of the table's tasks without a source), those methods alone,
    trained with the runs of the other tasks among them, in the task's folder with `label` added. A changed task's
    carrying methods get its source's run as generator_options.source, the methods `from_source` ([table]
    from_source) as one of their from_runs; a task without a source runs without either."""
    raw = copy.deepcopy(data)
    raw["trajectory"] = copy.deepcopy(task["trajectory"])
    carried = [m for m in raw.get("method", []) if (g := registry.GENERATORS.get(m.get("generator"))) and g.carries]
    learnt = [m for m in raw.get("method", []) if m.get("name") in from_source]
    if "source" in task:
        source = str(_folder(out, stage, task["source"]).resolve())
        for m in carried:
            m["generator_options"] = {**m.get("generator_options", {}), "source": source}
        for m in learnt:
            opts = m.get("generator_options", {})
            m["generator_options"] = {**opts, "from_runs": [*opts.get("from_runs", []), source]}
    else:
        raw["method"] = [m for m in raw.get("method", []) if m not in carried and m not in learnt]
    if others is None:
        raw["method"] = [m for m in raw.get("method", []) if m.get("name") not in trained]
    else:
        runs = [str(_folder(out, stage, n).resolve()) for n in others if n != task["name"]]
        raw["method"] = [{**m, "generator_options": {**m.get("generator_options", {}), "from_runs": runs}}
                         for m in raw.get("method", []) if m.get("name") in trained]
    folder = _folder(out, stage, task["name"] + (label if others is not None else ""))
    for assignment in [*stage.get("set", []), f"run.out={str(folder.resolve())!r}"]:
        scenario.set_override(raw, assignment, file=f"{path}: stage {stage['name']!r}")
    return scenario.parse(raw, file=f"{path} (task {task['name']!r})", base_dir=path.parent), folder


def _run(path: str, resolved: scenario.Scenario) -> str:
    from ..master import run_scenario
    return str(run_scenario(resolved, file=path, quiet=True))


def run_table(path: str | Path, read: tuple, out: str | Path, workers: int | None = None, only: str | None = None,
              log=print) -> dict:
    """Run every case not finished yet; read: read_table(path)'s; returns {(stage, task): run folder}."""
    path, out = Path(path), Path(out)
    data, table, tasks, stages = read
    if only is not None and not any(t["name"] == only for t in tasks):
        raise ScenarioError(path, "--only", f"no task named {only!r}")
    folders, trained = {}, list(table.get("from_other_tasks", []))
    plain = [t["name"] for t in tasks if "source" not in t]
    from_source = table.get("from_source", [])
    for stage in stages:
        # every task's folder (the table shows the finished ones), only --only's run
        cases = [(t, *case(path, data, t, stage, out, trained, from_source=from_source)) for t in tasks]
        todo = [(t, r, f) for t, r, f in cases if (only is None or t["name"] == only) and not is_finished(f, r)]
        log(f"reflearn tasks: {stage['name']}: {len(cases)} tasks, {len(cases) - len(todo)} finished, "
            f"{len(todo)} to run")
        for changed in (False, True):      # the sources first: the changed tasks start from their runs
            _run_cases(path, [c for c in todo if ("source" in c[0]) == changed], workers, log)
        folders.update({(stage["name"], t["name"]): [f] for t, _, f in cases})
        if trained:                         # last: they learn from the other tasks' runs
            late = [(t, *case(path, data, t, stage, out, trained, plain)) for t in tasks]
            _run_cases(path, [(t, r, f) for t, r, f in late if (only is None or t["name"] == only)
                              and not is_finished(f, r)], workers, log)
            for t, _, f in late:
                folders[(stage["name"], t["name"])].append(f)
    return folders


def _run_cases(path: Path, todo: list, workers: int | None, log) -> None:
    """Run the cases (task, resolved, folder): the first alone (it trains the stage's DNN and identifies it
    for the others), the rest in `workers` processes."""
    if todo:
        _run(str(path), todo[0][1])
        log(f"  {todo[0][0]['name']}: done")
    if len(todo) > 1:
        # spawned, not forked: a process forked after torch trained in this one hangs in its own training
        # (torch's thread pools do not survive a fork), as the from_other_tasks methods' did
        with ProcessPoolExecutor(max_workers=workers or usable_cores(), mp_context=get_context("spawn")) as pool:
            jobs = {pool.submit(_run, str(path), r): t for t, r, _ in todo[1:]}
            for job, t in jobs.items():
                job.result()
                log(f"  {t['name']}: done")


def _nm(value) -> str:
    return "n/a" if value is None else f"{value * 1000:.3g}"


def trials_to(errors: list[float], level: float) -> int | None:
    """The first trial (1-based) whose e_rms is at or below level; None if none."""
    return next((j + 1 for j, e in enumerate(errors) if e is not None and e <= level), None)


def settles(entry, floor: float | None) -> str:
    """The target column: trials to 2x the noise floor, or where the method settles and the part above its
    band (the e_rms its Q never lets it learn)."""
    errors = [it.e_rms for it in entry.iterations]
    if floor:
        j = trials_to(errors, 2 * floor)
        if j is not None:
            return str(j)
    last = entry.iterations[-1]
    above = last.quoted.get("e_rms_above_band")
    band = (entry.convergence or {}).get("q_cutoff_hz")
    why = f", {_nm(above)} above Q at {band:.0f} Hz" if above is not None and band else ""
    return f"not in {len(errors)}: {_nm(last.e_rms)}{why}"


def _metrics(folder):
    """A finished run folder's metrics; None for one not run (yet)."""
    try:
        return RunFolder(folder).read_metrics()
    except (OSError, ValueError, TypeError):
        return None


def markdown(table: dict, tasks: list[dict], stages: list[dict], folders: dict, command: str) -> str:
    """The tables of docs/tasks.md, from the run folders' metrics.json."""
    trials = list(table.get("trials", [3, 5, 10]))
    first, learning, targets = list(table.get("first", [])), list(table.get("learning", [])), targets_of(table)
    named = " and ".join(f"`{t}`" for t in targets)
    lines = [f"Generated by `{command}` from the runs in its output folder (e_rms in nm; a learning method's "
             f"columns are its trials {', '.join(map(str, trials))}; {named} to 2x: the first trial within twice the "
             "sensor-noise floor, or where it settles and the part of that above its Q; -: a method a row leaves out).", ""]
    for stage in stages:
        head = ["task", *(f"{m} 1" for m in first), *(f"{m} {'/'.join(map(str, trials))}" for m in learning),
                *(f"{t} to 2x floor" for t in targets)]
        lines += [f"### {stage['name']}", "", "| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
        floor = None
        for task in tasks:
            base, *late = folders.get((stage["name"], task["name"]), [None])
            metrics = _metrics(base)
            if metrics is None:
                lines.append(f"| {task['name']} | " + " | ".join("not run" for _ in head[1:]) + " |")
                continue
            runs = [metrics, *filter(None, map(_metrics, late))]
            floor = metrics.noise_floor_rms
            ms = {n: e for m in runs for n, e in m.methods.items()}

            def at(name, j):
                its = ms[name].iterations if name in ms else []
                return _nm(its[j - 1].e_rms) if len(its) >= j else "-"

            row = [task["name"], *(at(m, 1) for m in first),
                   *(" / ".join(at(m, j) for j in trials) for m in learning),
                   *(settles(ms[t], floor) if t in ms and ms[t].iterations else "-" for t in targets)]
            lines.append("| " + " | ".join(row) + " |")
        lines += ["", f"Sensor-noise floor of e_rms: {_nm(floor)} nm." if floor else "", ""]
    return "\n".join(lines)


def command(args) -> int:
    out = Path(args.out or Path("results") / f"tasks_{Path(args.table).stem}")
    read = read_table(args.table)
    folders = run_table(args.table, read, out, args.workers, args.only, log=lambda m: print(m, file=sys.stderr))
    _, table, tasks, stages = read
    text = markdown(table, tasks, stages, folders, f"reflearn tasks {args.table}")
    atomic_write_text(out / "tasks.md", text)
    if args.doc:
        write_doc(Path(args.doc), text)
    print(out / "tasks.md")
    return 0


BEGIN, END = "<!-- tasks: generated by reflearn tasks; do not edit by hand -->", "<!-- end of tasks -->"


def write_doc(doc: Path, text: str) -> None:
    """The tables between BEGIN and END of `doc` (appended with both where it has none)."""
    old = doc.read_text() if doc.exists() else ""
    block = f"{BEGIN}\n{text}\n{END}"
    if BEGIN in old and END in old:
        new = old[:old.index(BEGIN)] + block + old[old.index(END) + len(END):]
    else:
        new = old + ("\n" if old and not old.endswith("\n") else "") + block + "\n"
    atomic_write_text(doc, new)
