"""The reflearn command: verbs in the manner of fmpy's CLI.

  reflearn build [--force] [--out DIR]     build every FMU under fmus/
  reflearn info FMU                        a plant's interface as the master sees it
  reflearn run SCENARIO [--out DIR] [--set key=value ...]
  reflearn train SCENARIO                  collect data, train and export the DNN
  reflearn validate FMU [--map S=NAME]     can this vendor FMU be driven by the learners?
  reflearn identify SCENARIO [--out DIR]  the closed loop as FIR models, Bode plot, bandwidth and delay
  reflearn bench [--steps N] [--repeat R]  cost per step against a C driver, fmpy and libcosim
  reflearn export RUN_DIR --reference {csv,mat,fmu} | --system {ssp,osp} | --learner fmu | --system {ssp,osp} --learner
  reflearn export MODEL --generator fmu
  reflearn sweep SCENARIO --grid K=V1,V2 [--random K=DIST] [--workers W | --scheduler ADDR]
  reflearn trial start SCENARIO --out DIR | update DIR RECORDING | status DIR | excite SCENARIO --out DIR
  reflearn trial run SCENARIO --out DIR --device 'command:PROGRAM {table} {recording} ...' | fmu:FMU [--trials N]
  reflearn train SCENARIO --from-recordings DIR   the DNN from the recordings of `trial excite`'s tables
  reflearn train SCENARIO --from-runs RUN_DIR...   the DNN with the references earlier runs' learners found added
"""
from __future__ import annotations

# Each subcommand imports its modules when it runs (deferred on purpose: `reflearn --help` and
# `reflearn build` should not wait for torch, matplotlib, dask or onnxruntime to load).

import argparse
import json
import sys
from pathlib import Path

from . import __version__
from .scenario import SCENARIO_HELP, SET_HELP

MAP_HELP = "our signal (x_r, x, u_ff, d) -> the FMU's variable, e.g. --map x_r=setpoint (repeatable)"


def _cmd_build(args):
    from .fmi.build import DEFAULT_OUT_DIR, build_all
    # what was built (progress) to stderr, the FMUs' paths (the result, for scripts) to stdout
    paths = build_all(Path(args.out) if args.out else DEFAULT_OUT_DIR, force=args.force,
                      log=lambda m: print(m, file=sys.stderr))
    for p in paths:
        print(p)
    return 0


def _cmd_info(args):
    from .fmi.component import FmuComponent, VariableMap, declared_unit
    from .wiring import resolve_fmu
    try:
        names = _pairs(args.map, "map")
    except SystemExit as e:
        print(e, file=sys.stderr)
        return 2
    from .axes import SINGLE, XY
    from .fmi.component import FmuError
    path = resolve_fmu(args.fmu, args.fmi_version)
    try:            # an XY stage (y_r and y too) shows the signals a scan's run connects
        comp, axes = FmuComponent(path, VariableMap(names), inputs=XY.inputs(), outputs=XY.outputs(),
                                  required=XY.required()), XY
    except FmuError:
        comp, axes = FmuComponent(path, VariableMap(names), required=SINGLE.required()), SINGLE
    md = comp.md
    info = {"fmu": str(comp.path), "fmi_version": md.fmiVersion, "model": md.modelName, "step": comp.step,
            **({"axes": list(axes.names)} if axes.multi else {}), "signals": [{"signal": m.signal, "variable": m.variable, "causality": m.causality, "scale": m.scale}
                        for m in list(comp.inputs.values()) + list(comp.outputs.values())],
            "parameters": [{"name": v.name, "start": v.start, "unit": declared_unit(v), "description": v.description}
                           for v in md.modelVariables if v.causality == "parameter"]}
    comp.close()
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{comp.path.name}: FMI {md.fmiVersion} co-simulation, model {md.modelName!r}, "
          f"step {comp.step:g} s (DefaultExperiment)")
    print("Signals the master connects (ours -> FMU variable, scale)" +
          (f"; two axes, {' and '.join(axes.names)}: a scan scenario's (trajectory.kind raster, ...):" if axes.multi
           else ":"))
    for m in info["signals"]:
        print(f"  {m['signal']:7s} -> {m['variable']:12s} {m['causality']:7s} scale {m['scale']:g}")
    print("Parameters:")
    for v in info["parameters"]:
        print(f"  {v['name']:14s} = {str(v['start']):>24s} {v['unit'] or '':10s} {v['description'] or ''}")
    return 0


def _cmd_run(args):
    from . import api        # the command is the Python API's reflearn.run, printed
    from .report import markdown_table
    result = api.run(args.scenario, out=args.resume or args.out or None, resume=bool(args.resume),
                     quiet=args.quiet, sets=args.set, force=args.force)
    metrics = result.metrics
    print(markdown_table(metrics))
    print(f"report: {result.folder / 'report.md'}")
    failed = [n for n, m in metrics.methods.items() if m.status == "failed"]
    for n in failed:
        print(f"reflearn run: {n}: {metrics.methods[n].message or 'failed'}", file=sys.stderr)
    return 1 if failed else 0


def _cmd_train(args):
    from . import scenario
    from .dnn.network import ModelError
    from .export.generator import export_generator
    from .wiring import train_models
    resolved = scenario.load(args.scenario, list(args.set))
    if args.from_runs:
        resolved = _with_runs(resolved, args.from_runs)
    if args.from_recordings:
        if resolved.trial is None:
            raise scenario.ScenarioError(args.scenario, "trial", "--from-recordings needs a [trial] section (the "
                                         "recordings' columns, units and the stage's limits)")
        from .run_folder import RunFolderError
        from .trial.recording import RecordingError
        from .trial.state import TrialError
        from .trial.training import train_from_recordings
        try:
            paths = train_from_recordings(resolved, args.from_recordings, force=args.force)
        except (RecordingError, TrialError, RunFolderError) as e:
            print(f"reflearn train: error: {e}", file=sys.stderr)
            return 1
        for path in paths:
            print(path)
        return 0
    models = train_models(resolved, force=args.force, file=args.scenario)
    if not models:
        raise ModelError(f"{args.scenario}: no method with generator = 'dnn' or 'forward_dnn'")
    if args.from_runs:
        print(f"reflearn train: a run uses this model when its [dnn] says from_runs = "
              f"{json.dumps(list(resolved.dnn.from_runs))}", file=sys.stderr)
    for kind, model_dir in dict.fromkeys(models):        # a model several methods share: once
        print(model_dir)
        # the same generator as a C FMU, for hosts that are not our master (a scan's: one per axis)
        for folder in [model_dir] if kind == "inverse" else [model_dir / a for a in resolved.axes.names] \
                if kind == "inverse per axis" else []:
            print(export_generator(folder, folder / "generator.fmu"))
    return 0


def _with_runs(resolved, runs):
    """The scenario with --from-runs' folders (relative to the working directory) added to [dnn] from_runs."""
    from dataclasses import replace
    added = tuple(str(Path(r).resolve()) for r in runs)
    return replace(resolved, dnn=replace(resolved.dnn, from_runs=tuple(resolved.dnn.from_runs) + added))


def _cmd_trial(args):
    from .trial.session import command
    return command(args)


def _pairs(items, what, convert=str):
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"reflearn: --{what} expects SIGNAL=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = convert(v)
        except ValueError:
            raise SystemExit(f"reflearn: --{what} {item!r}: {v!r} is not a number") from None
    return out


def _seconds(text: str) -> float:
    """A time limit: a finite number of seconds, at least 1 (argparse: exit 2 otherwise)."""
    import math
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and 1 <= value <= 86400):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number of seconds from 1 to 86400")
    return value


def _cmd_validate(args):
    from .tools.validate import format_report, validate
    try:
        names, scales = _pairs(args.map, "map"), _pairs(args.scale, "scale", float)
    except SystemExit as e:
        print(e, file=sys.stderr)
        return 2
    axes, resolved, parameters, step = None, None, {}, args.step
    if args.scenario:      # the loop the scenario will run: its map, its plant parameters and step, its [identify]
        from . import scenario
        resolved = scenario.load(args.scenario)
        if resolved.plant is None:
            raise scenario.ScenarioError(args.scenario, "plant", "validate checks a plant FMU with the scenario's "
                                         "[plant.map]; this scenario drives a real stage ([trial]) and has none")
        axes = resolved.axes
        for sig, entry in resolved.plant.map.items():
            names.setdefault(sig, entry.name)
            if entry.scale is not None:
                scales.setdefault(sig, entry.scale)
        parameters = dict(resolved.plant.parameters)
        step = step or resolved.plant.step or None
    if axes is None or not axes.multi:
        rep = validate(args.fmu, names, scales, timeout=args.timeout, step=step, identify=args.identify,
                       parameters=parameters, resolved=resolved)
        print(json.dumps(rep.to_json(), indent=2) if args.json else format_report(rep))
        return 0 if rep.ok else 1
    # a scan: each axis checked as the validator checks one (its signals as x_r, x, ...; the others at rest),
    # reported in that axis's names
    from .axes import axis_signals, renaming
    from .tools.validate import for_axis
    single, reports = axis_signals("x", False), {}
    for s in axes.signals:
        ours = renaming(single, s)         # x_r -> y_r, ...: the validator's names -> this axis's
        axis_names = {r: names.get(n, n) for r, n in ours.items()}
        axis_scales = {r: scales[n] for r, n in ours.items() if n in scales}
        reports[s.axis] = for_axis(validate(args.fmu, axis_names, axis_scales, timeout=args.timeout, step=step,
                                            identify=args.identify, parameters=parameters), s)
    ok = all(r.ok for r in reports.values())
    if args.json:
        print(json.dumps({"fmu": args.fmu, "driveable": ok, "axes": {a: r.to_json() for a, r in reports.items()}},
                         indent=2))
    else:
        print("\n\n".join(f"== axis {a} (the other axis at rest) ==\n{format_report(r)}" for a, r in reports.items()))
        if ok:
            print(f"\n{args.scenario} can drive it: each axis's [plant.map] lines above are the map of its axis.")
    return 0 if ok else 1


def _cmd_bench(args):
    from .tools.bench import format_bench, run_bench
    log = (lambda *_: None) if args.json else (lambda m: print(m, file=sys.stderr, flush=True))
    result = run_bench(args.steps, args.repeat, args.learner_samples, args.long_durations, args.set, log=log,
                       long_periods=args.long_periods)
    print(json.dumps(result, indent=2) if args.json else format_bench(result))
    return 0


def _cmd_export(args):
    from .export.reference import ExportError, export_reference, load_reference
    from .export.system import export_system
    from .outputs import check_output_file
    if args.out:
        check_output_file(args.out, args.force)
    try:
        if args.learner:
            if args.generator or args.reference:
                print("reflearn export: error: --learner goes alone or with --system", file=sys.stderr)
                return 2
            if args.iteration is not None:
                print("reflearn export: error: --learner starts from the method's iteration 1; --iteration does not "
                      "apply", file=sys.stderr)
                return 2
            if args.plant_units and args.system:
                print("reflearn export: error: --plant-units is for --learner fmu alone (a --system export puts the "
                      "learner in the plant's unit where it can)", file=sys.stderr)
                return 2
            from .export.learner import export_learner, learner_task
            from .export.system import export_learning_system
            if args.system:
                path = export_learning_system(args.run_dir, args.system, args.out, args.method, args.repetitions)
            else:
                path = export_learner(args.run_dir, args.out, args.method, args.fmi_version, args.repetitions,
                                      args.axis, args.plant_units)
            task = learner_task(args.run_dir, args.method, None if args.system else args.axis)
            reps = args.repetitions or task.iterations
            return _exported(args, path, f"{task.start.method}: learner from iteration 1, e_rms {task.start.e_rms:.4g} "
                             f"um, {reps} repetitions of {len(task.start.t)} samples", method=task.start.method,
                             iteration=1, e_rms=task.start.e_rms, repetitions=reps)
        if not (args.generator or args.reference or args.system):
            print("reflearn export: error: one of --generator, --reference, --system, --learner is required",
                  file=sys.stderr)
            return 2
        if args.plant_units and args.reference != "fmu":
            print("reflearn export: error: --plant-units is for --learner fmu and --reference fmu (a --system export "
                  "puts the player in the plant's units by itself)", file=sys.stderr)
            return 2
        if args.generator:
            from .export.generator import export_generator
            return _exported(args, export_generator(args.run_dir, args.out, args.fmi_version), "")
        if args.reference:
            path = export_reference(args.run_dir, args.reference, args.out, args.iteration, args.method,
                                    args.fmi_version, args.axis, args.plant_units)
        else:
            path = export_system(args.run_dir, args.system, args.out, args.iteration, args.method)
        kept = load_reference(args.run_dir, args.iteration, args.method, args.axis)
    except ExportError as e:
        print(f"reflearn export: error: {e}", file=sys.stderr)
        return 1
    return _exported(args, path, f"{kept.method}, iteration {kept.iteration}, e_rms {kept.e_rms:.4g} um",
                     method=kept.method, iteration=kept.iteration, e_rms=kept.e_rms)


def _exported(args, path, summary: str, **fields) -> int:
    """What `reflearn export` wrote: one line, or with --json an object."""
    if args.json:
        print(json.dumps({"path": str(path), **fields}, indent=2))
    else:
        print(f"{path}  ({summary})" if summary else path)
    return 0


def _cmd_identify(args):
    from . import scenario
    from .outputs import claim_folder
    from .tools.identify import format_summary, identify
    resolved = scenario.load(args.scenario, list(args.set))
    out = Path(args.out) if args.out else Path("models") / f"ident-{resolved.run.name}"
    claim_folder(out, "identify.json", args.force)
    print(format_summary(identify(resolved, out, plot=not args.no_plot)))
    print(f"bode plot: {out / 'bode.png'}" if not args.no_plot else f"models: {out}")
    return 0


def _cmd_tasks(args):
    from .tools.tasks import command
    return command(args)


def _cmd_sweep(args):
    from .tools.sweep import command
    return command(args)


def _run_commands(sub) -> None:
    """build, info, run, train: the commands of the run itself."""
    p = sub.add_parser("build", help="build the FMUs under fmus/ (skips what is up to date)")
    p.add_argument("--force", action="store_true", help="rebuild even what is up to date")
    p.add_argument("--out", help="output folder (default build/fmus)")
    p.set_defaults(func=_cmd_build)
    p = sub.add_parser("info", help="show a plant FMU's interface the way the master sees it")
    p.add_argument("fmu", help="FMU path or bundled:NAME")
    p.add_argument("--fmi-version", type=int, default=2, choices=(2, 3), help="of a bundled FMU (default 2)")
    p.add_argument("--map", action="append", default=[], metavar="SIGNAL=NAME", help=MAP_HELP)
    p.add_argument("--json", action="store_true", help="the interface as JSON")
    p.set_defaults(func=_cmd_info)
    p = sub.add_parser("run", help="run a scenario file")
    p.add_argument("scenario", help=SCENARIO_HELP)
    p.add_argument("--out", help="output folder (default results/NAME)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--resume", metavar="DIR", help="continue an interrupted run in DIR from its last finished iteration")
    p.add_argument("--force", action="store_true", help="write into an --out that holds another run or other files "
                                                        "(never a trial folder, a link or a device)")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("train", help="collect training data, train and export the scenario's DNN")
    p.add_argument("scenario", help=SCENARIO_HELP)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    p.add_argument("--force", action="store_true", help="retrain even if a matching model exists")
    p.add_argument("--from-recordings", metavar="DIR", help="train from the recordings of `reflearn trial excite`'s "
                                                            "tables in DIR (DIR/recordings/) instead of a plant FMU")
    p.add_argument("--from-runs", nargs="+", metavar="RUN_DIR",
                   help="add the kept iteration of every learning method of these run folders (its measured x and "
                   "played x_r) to the inverse DNN's training runs, as [dnn] from_runs does; with --from-recordings, "
                   "trial folders of the same stage (the kept trial of each learning method)")
    p.set_defaults(func=_cmd_train)


EXPORT_HELP = "a run's learned reference as CSV, .mat or player FMU, or the replay system as SSP / OSP"


def _export_arguments(p) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", help="a finished run folder (results/NAME), or a model folder "
                                                      "(models/dnn-...) with --generator")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--generator", choices=("fmu",), help="the trained DNN generator as a self-contained C FMU")
    what.add_argument("--reference", choices=("csv", "mat", "fmu"), help="the reference x_r (and u_ff) with its time base")
    what.add_argument("--system", choices=("ssp", "osp"), help="reference player + the run's plant, connected; "
                                                               "with --learner: learner FMU + plant in a loop")
    p.add_argument("--learner", nargs="?", const="fmu", choices=("fmu",),
                   help="the run's learning method as the C learner FMU (x_d, the iteration-1 reference and the "
                        "settings inside); with --system ssp|osp: that FMU and the plant FMU in a loop")
    p.add_argument("--plant-units", action="store_true",
                   help="--learner fmu: x, x_d, x_r and the tables in the unit the run's plant declares for them "
                        "(e.g. m; scale set to match) instead of um; --reference fmu: the player's x_r and u_ff "
                        "in the units of the plant inputs they drive")
    p.add_argument("--repetitions", type=int, help="--learner: repetitions in the DefaultExperiment "
                                                   "(default: the run's iterations of the method)")
    p.add_argument("--iteration", type=int, help="default: the kept iteration (metrics.json final_iteration)")
    p.add_argument("--method", help="default: the method with the lowest kept e_rms")
    p.add_argument("--axis", help="a scan's axis (x or y): --reference and --learner export one axis at a time")
    p.add_argument("--fmi-version", type=int, default=2, choices=(2, 3), help="of an exported FMU")
    p.add_argument("--out", help="output file (default RUN_DIR/export/METHOD_iter_NNN.EXT); a new file, or one "
                                 "to replace with --force (never a device, a link or the run's own records)")
    p.add_argument("--force", action="store_true", help="replace an --out file that exists")
    p.add_argument("--json", action="store_true", help="what was written, as JSON on stdout")
    p.set_defaults(func=_cmd_export)


def _tool_commands(sub) -> None:
    """validate, bench, export, sweep, trial: the tools around the run."""
    p = sub.add_parser("validate", help="check whether a vendor plant FMU can be driven by the learners")
    p.add_argument("fmu", help="the vendor's FMU file")
    p.add_argument("--map", action="append", default=[], metavar="SIGNAL=NAME", help=MAP_HELP)
    p.add_argument("--scale", action="append", default=[], metavar="SIGNAL=FACTOR",
                   help="value_fmu = value_ours * FACTOR, where the FMU declares no convertible unit")
    p.add_argument("--scenario", help="take the map, plant parameters and step (and [identify]) from a scenario")
    p.add_argument("--json", action="store_true", help="the report as JSON")
    p.add_argument("--timeout", type=_seconds, default=60.0, help="seconds for the behaviour checks")
    p.add_argument("--step", type=float, metavar="SECONDS",
                   help="communication step (default: the DefaultExperiment stepSize; needed without one)")
    p.add_argument("--identify", action="store_true",
                   help="also identify the loop x_r -> x (a 2 s run) and predict which learners converge on it")
    p.set_defaults(func=_cmd_validate)
    p = sub.add_parser("identify", help="identify the scenario's closed loop (x_r -> x, u_ff -> x) as FIR models")
    p.add_argument("scenario", help=SCENARIO_HELP)
    p.add_argument("--out", help="output folder (default models/ident-NAME)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    p.add_argument("--no-plot", action="store_true", help="skip the Bode plot")
    p.add_argument("--force", action="store_true", help="write into an --out that holds other files (never a "
                                                        "trial folder, a link or a device)")
    p.set_defaults(func=_cmd_identify)
    p = sub.add_parser("bench", help="measure the cost per step of the master against a C driver and others")
    p.add_argument("--steps", type=int, default=100_000, help="steps per measured loop (default 100000)")
    p.add_argument("--repeat", type=int, default=5, help="repeats of each loop; the median is reported (default 5)")
    p.add_argument("--long-durations", type=lambda v: [float(d) for d in v.split(",")], default=[2.0, 10.0, 60.0],
                   metavar="S,S,...", help="trajectories [s] of the main job's long runs (default 2,10,60)")
    p.add_argument("--long-periods", type=lambda v: [int(n) for n in v.split(",")], default=[100, 1000],
                   metavar="N,N,...", help="periods of the continuous scan's runs (scenarios/long_scan.toml; "
                                           "default 100,1000)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key in every job the bench runs (e.g. smaller training)")
    p.add_argument("--learner-samples", type=int, default=20_000,
                   help="samples per repetition of the learner FMU's doStep timing")
    p.add_argument("--json", action="store_true", help="the results as JSON on stdout")
    p.set_defaults(func=_cmd_bench)
    _export_arguments(sub.add_parser("export", help=EXPORT_HELP))
    p = sub.add_parser("sweep", help="run a scenario over a grid or a seeded sample of overrides, on Dask")
    _sweep_arguments(p)
    p.set_defaults(func=_cmd_sweep)
    p = sub.add_parser("trial", help="learn on a real stage trial by trial from recorded files "
                                     "(start | update | status | excite)")
    _trial_arguments(p)
    p.set_defaults(func=_cmd_trial)


def _tasks_arguments(p) -> None:
    p.add_argument("table", help="a task table (a scenario with [table], [[task]] and [[stage]]: "
                   "scenarios/tables/tasks.toml)")
    p.add_argument("--out", help="run folders and tasks.md (default results/tasks_NAME)")
    p.add_argument("--doc", help="also write the tables into this markdown file (between its tasks markers)")
    p.add_argument("--workers", type=int, help="processes for a stage's tasks (default: the usable cores)")
    p.add_argument("--only", help="run only the task of this name")
    p.set_defaults(func=_cmd_tasks)


def _sweep_arguments(p) -> None:
    """The `reflearn sweep` arguments on an argparse parser."""
    p.add_argument("scenario", help=SCENARIO_HELP)
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="vary KEY over these values (TOML values, no commas); several --grid: their product")
    p.add_argument("--random", action="append", default=[], metavar="KEY=DIST",
                   help="draw KEY from uniform(a,b), loguniform(a,b), normal(mu,sigma), randint(a,b) "
                        "or choice(v1,v2,...), once per sample")
    p.add_argument("--samples", type=int, help="random samples per grid point (default 10 with --random)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random samples")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a key in every case")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="LocalCluster worker processes (default: the usable cores)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--out", help="output folder (default results/sweep_NAME)")


def _trial_arguments(p) -> None:
    """The `reflearn trial` subcommands on an argparse parser."""
    sub = p.add_subparsers(dest="trial_command", required=True)
    q = sub.add_parser("start", help="write the first reference and the learner's state into DIR")
    q.add_argument("scenario", help=SCENARIO_HELP)
    q.add_argument("--out", required=True, metavar="DIR", help="the trial folder to write")
    q.add_argument("--model", help="the DNN model folder (from `reflearn train --from-recordings`) for generator 'dnn'")
    q.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    q = sub.add_parser("update", help="learn from one recorded trial and write the next reference")
    q.add_argument("dir", metavar="DIR", help="the trial folder (from `reflearn trial start`)")
    q.add_argument("recording", metavar="RECORDING", help="the recorded trial: CSV (or other text) or .mat")
    q.add_argument("--method", help="which method's trial this is (when DIR holds several)")
    q = sub.add_parser("run", help="start (or continue) DIR, then per trial have the device play and record it and "
                                   "learn from the recording, until converged, stopped or --trials")
    q.add_argument("scenario", help=SCENARIO_HELP)
    q.add_argument("--out", required=True, metavar="DIR", help="the trial folder to write or to continue")
    q.add_argument("--device", required=True, metavar="SPEC",
                   help="command:PROGRAM ARG ... with {table} (or {table_x} {table_y}), {recording}, {trial}, "
                        "{method}, e.g. 'command:python scripts/simulated_stage.py {table} {recording} --seed {trial}'; "
                        "or fmu:FMU, a plant FMU (bundled:NAME or a path) played here, never reset between trials")
    q.add_argument("--trials", type=int, help="play at most this many trials now (default: until converged or stopped)")
    q.add_argument("--method", help="which method to play (when DIR holds several)")
    q.add_argument("--recording-suffix", default=".csv", help="the recording's file suffix: .csv (default) or .mat")
    q.add_argument("--device-timeout", type=_seconds, default=3600.0, help="seconds one trial may take (3600)")
    q.add_argument("--dry-run", action="store_true", help="print what the device would be sent for the next trial "
                   "(a controller is asked only what it is: its axes, units, limits, servo) and change nothing")
    q.add_argument("--model", help="the DNN model folder (from `reflearn train --from-recordings`) for generator 'dnn'")
    q.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    q = sub.add_parser("status", help="where the trials in DIR stand, and what to play next")
    q.add_argument("dir", metavar="DIR", help="the trial folder (from `reflearn trial start`)")
    q = sub.add_parser("excite", help="write the DNN's excitation references (x_r = x_d) as wave-generator tables")
    q.add_argument("scenario", help=SCENARIO_HELP)
    q.add_argument("--out", required=True, metavar="DIR", help="the trial folder to write")
    q.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)


def _expected_errors() -> tuple:
    """Every error class that means "this input or this environment cannot be used", not a bug: one line, exit 1."""
    from .checkpoint import CheckpointError
    from .dnn.network import ModelError
    from .export.reference import ExportError
    from .fmi.archive import UnsafeArchive
    from .fmi.build import BuildError
    from .fmi.component import FmuError
    from .outputs import OutputRefused
    from .results import FolderBusy
    from .roles import LearnerFailed
    from .scenario import ScenarioError
    from .trial.recording import RecordingError
    from .trial.state import TrialError
    return (ScenarioError, CheckpointError, FmuError, UnsafeArchive, ModelError, ExportError, BuildError,
            FolderBusy, OutputRefused, RecordingError, TrialError, LearnerFailed, OSError, MemoryError)


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    if isinstance(e, MemoryError):
        return f"out of memory ({text})"
    if isinstance(e, OSError) and e.filename is not None and str(e.filename) not in text:
        return f"{e.filename}: {text}"
    return text


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="reflearn", description=__doc__.split("\n")[0])
    parser.add_argument("--version", action="version", version=f"reflearn {__version__}")
    parser.add_argument("--debug", action="store_true", help="a traceback for every error (for bug reports)")
    sub = parser.add_subparsers(dest="command", required=True)
    _run_commands(sub)
    _tool_commands(sub)
    _tasks_arguments(sub.add_parser("tasks", help="run a scenario's methods on a table of tasks and stages, "
                                    "and write the table"))
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv          # anywhere on the line: `reflearn run S --debug` too
    args = make_parser().parse_args([a for a in argv if a != "--debug"])
    args.debug = debug
    try:
        return args.func(args)
    except BrokenPipeError:     # `reflearn info ... | head`
        return 0
    except KeyboardInterrupt:
        print("reflearn: interrupted; finished iterations are on disk", file=sys.stderr)
        return 130
    except Exception as e:
        if args.debug or not isinstance(e, _expected_errors()):
            raise
        print(f"reflearn {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
