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
  reflearn train SCENARIO --from-recordings DIR   the DNN from the recordings of `trial excite`'s tables
"""
from __future__ import annotations

# Each subcommand imports its modules when it runs (deferred on purpose: `reflearn --help` and
# `reflearn build` should not wait for torch, matplotlib, dask or onnxruntime to load).

import argparse
import sys
from pathlib import Path


def _cmd_build(args):
    from .fmi.build import DEFAULT_OUT_DIR, build_all
    paths = build_all(Path(args.out) if args.out else DEFAULT_OUT_DIR, force=args.force)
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
    comp = FmuComponent(resolve_fmu(args.fmu, args.fmi_version), VariableMap(names), required=("x_r", "x"))
    md = comp.md
    print(f"{comp.path.name}: FMI {md.fmiVersion} co-simulation, model {md.modelName!r}, "
          f"step {comp.step:g} s (DefaultExperiment)")
    print("Signals the master connects (ours -> FMU variable, scale):")
    for m in list(comp.inputs.values()) + list(comp.outputs.values()):
        print(f"  {m.signal:7s} -> {m.variable:12s} {m.causality:7s} scale {m.scale:g}")
    print("Parameters:")
    for v in md.modelVariables:
        if v.causality == "parameter":
            unit = declared_unit(v) or ""
            print(f"  {v.name:14s} = {str(v.start):>24s} {unit:10s} {v.description or ''}")
    comp.close()
    return 0


def _cmd_run(args):
    import json
    from . import scenario
    from .master import run_scenario
    from .report import markdown_table
    overrides = list(args.set)
    out = args.resume or args.out
    if out:
        overrides.append(f"run.out={json.dumps(str(out))}")
    resolved = scenario.load(args.scenario, overrides)
    root = run_scenario(resolved, file=args.scenario, quiet=args.quiet, resume=bool(args.resume))
    from .results import RunFolder
    metrics = RunFolder(root).read_metrics()
    print(markdown_table(metrics))
    print(f"report: {root / 'report.md'}")
    failed = [n for n, m in metrics["methods"].items() if m.get("status") == "failed"]
    for n in failed:
        print(f"reflearn run: {n}: {metrics['methods'][n].get('message', 'failed')}", file=sys.stderr)
    return 1 if failed else 0


def _cmd_train(args):
    from . import scenario
    from .dnn.network import ModelError
    from .export.generator import export_generator
    from .wiring import train_models
    resolved = scenario.load(args.scenario, list(args.set))
    if args.from_recordings:
        if "trial" not in resolved:
            raise scenario.ScenarioError(args.scenario, "trial", "--from-recordings needs a [trial] section (the "
                                         "recordings' columns, units and the stage's limits)")
        from .trial.recording import RecordingError
        from .trial.state import TrialError
        from .trial.training import train_from_recordings
        try:
            paths = train_from_recordings(resolved, args.from_recordings, force=args.force)
        except (RecordingError, TrialError) as e:
            print(f"reflearn train: error: {e}", file=sys.stderr)
            return 1
        for path in paths:
            print(path)
        return 0
    models = train_models(resolved, force=args.force, file=args.scenario)
    if not models:
        raise ModelError(f"{args.scenario}: no method with generator = 'dnn' or 'forward_dnn'")
    for kind, model_dir in models:
        print(model_dir)
        if kind == "inverse":     # the same generator as a C FMU, for hosts that are not our master
            print(export_generator(model_dir, model_dir / "generator.fmu"))
    return 0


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


def _cmd_validate(args):
    import json
    from .tools.validate import format_report, validate
    try:
        names, scales = _pairs(args.map, "map"), _pairs(args.scale, "scale", float)
    except SystemExit as e:
        print(e, file=sys.stderr)
        return 2
    if args.scenario:
        from . import scenario
        resolved = scenario.load(args.scenario)
        for sig, entry in resolved["plant"]["map"].items():
            names.setdefault(sig, entry["name"])
            if "scale" in entry:
                scales.setdefault(sig, entry["scale"])
    rep = validate(args.fmu, names, scales, timeout=args.timeout)
    print(json.dumps(rep.to_json(), indent=2) if args.json else format_report(rep))
    return 0 if rep.ok else 1


def _cmd_bench(args):
    import json
    from .tools.bench import format_bench, run_bench
    log = (lambda *_: None) if args.json else (lambda m: print(m, file=sys.stderr, flush=True))
    result = run_bench(args.steps, args.repeat, args.hybrid_duration, log=log)
    print(json.dumps(result, indent=2) if args.json else format_bench(result))
    return 0


def _cmd_export(args):
    from .export.reference import ExportError, export_reference, load_reference
    from .export.system import export_system
    try:
        if args.learner:
            if args.generator or args.reference:
                print("reflearn export: error: --learner goes alone or with --system", file=sys.stderr)
                return 2
            if args.iteration is not None:
                print("reflearn export: error: --learner starts from the method's iteration 1; --iteration does not "
                      "apply", file=sys.stderr)
                return 2
            from .export.learner import export_learner, learner_task
            from .export.system import export_learning_system
            if args.system:
                path = export_learning_system(args.run_dir, args.system, args.out, args.method, args.repetitions)
            else:
                path = export_learner(args.run_dir, args.out, args.method, args.fmi_version, args.repetitions)
            task = learner_task(args.run_dir, args.method)
            print(f"{path}  ({task.start.method}: learner from iteration 1, e_rms {task.start.e_rms:.4g} um, "
                  f"{args.repetitions or task.iterations} repetitions of {len(task.start.t)} samples)")
            return 0
        if not (args.generator or args.reference or args.system):
            print("reflearn export: error: one of --generator, --reference, --system, --learner is required",
                  file=sys.stderr)
            return 2
        if args.generator:
            from .export.generator import export_generator
            path = export_generator(args.run_dir, args.out, args.fmi_version)
            print(path)
            return 0
        if args.reference:
            path = export_reference(args.run_dir, args.reference, args.out, args.iteration, args.method,
                                    args.fmi_version)
        else:
            path = export_system(args.run_dir, args.system, args.out, args.iteration, args.method)
        kept = load_reference(args.run_dir, args.iteration, args.method)
    except ExportError as e:
        print(f"reflearn export: error: {e}", file=sys.stderr)
        return 1
    print(f"{path}  ({kept.method}, iteration {kept.iteration}, e_rms {kept.e_rms:.4g} um)")
    return 0


def _cmd_identify(args):
    from . import scenario
    from .tools.identify import format_summary, identify
    resolved = scenario.load(args.scenario, list(args.set))
    out = Path(args.out) if args.out else Path("models") / f"ident-{resolved['run']['name']}"
    print(format_summary(identify(resolved, out, plot=not args.no_plot)))
    print(f"bode plot: {out / 'bode.png'}" if not args.no_plot else f"models: {out}")
    return 0


def _cmd_sweep(args):
    from .tools.sweep import command
    return command(args)


def _run_commands(sub) -> None:
    """build, info, run, train: the commands of the run itself."""
    p = sub.add_parser("build", help="build the FMUs under fmus/ (skips what is up to date)")
    p.add_argument("--force", action="store_true")
    p.add_argument("--out", help="output folder (default build/fmus)")
    p.set_defaults(func=_cmd_build)
    p = sub.add_parser("info", help="show a plant FMU's interface the way the master sees it")
    p.add_argument("fmu", help="FMU path or bundled:NAME")
    p.add_argument("--fmi-version", type=int, default=2, choices=(2, 3))
    p.add_argument("--map", action="append", default=[], metavar="SIGNAL=NAME")
    p.set_defaults(func=_cmd_info)
    p = sub.add_parser("run", help="run a scenario file")
    p.add_argument("scenario")
    p.add_argument("--out", help="output folder (default results/NAME)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set run.iterations=3")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--resume", metavar="DIR", help="continue an interrupted run in DIR from its last finished iteration")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("train", help="collect training data, train and export the scenario's DNN")
    p.add_argument("scenario")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--force", action="store_true", help="retrain even if a matching model exists")
    p.add_argument("--from-recordings", metavar="DIR", help="train from the recordings of `reflearn trial excite`'s "
                                                            "tables in DIR (DIR/recordings/) instead of a plant FMU")
    p.set_defaults(func=_cmd_train)


def _tool_commands(sub) -> None:
    """validate, bench, export, sweep, trial: the tools around the run."""
    p = sub.add_parser("validate", help="check whether a vendor plant FMU can be driven by the learners")
    p.add_argument("fmu")
    p.add_argument("--map", action="append", default=[], metavar="SIGNAL=NAME", help="e.g. --map x_r=setpoint")
    p.add_argument("--scale", action="append", default=[], metavar="SIGNAL=FACTOR",
                   help="value_fmu = value_ours * FACTOR, where the FMU declares no convertible unit")
    p.add_argument("--scenario", help="take the variable map from a scenario file")
    p.add_argument("--json", action="store_true", help="the report as JSON")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds for the behaviour checks")
    p.set_defaults(func=_cmd_validate)
    p = sub.add_parser("identify", help="identify the scenario's closed loop (x_r -> x, u_ff -> x) as FIR models")
    p.add_argument("scenario")
    p.add_argument("--out", help="output folder (default models/ident-NAME)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="e.g. --set identify.duration=4")
    p.add_argument("--no-plot", action="store_true", help="skip the Bode plot")
    p.set_defaults(func=_cmd_identify)
    p = sub.add_parser("bench", help="measure the cost per step of the master against a C driver and others")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--hybrid-duration", type=float, default=10.0, help="trajectory of the end-to-end hybrid run [s]")
    p.add_argument("--json", action="store_true", help="the results as JSON on stdout")
    p.set_defaults(func=_cmd_bench)
    p = sub.add_parser("export", help="a run's learned reference as CSV, .mat or player FMU, or the replay "
                                      "system as SSP / OSP")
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
    p.add_argument("--repetitions", type=int, help="--learner: repetitions in the DefaultExperiment "
                                                   "(default: the run's iterations of the method)")
    p.add_argument("--iteration", type=int, help="default: the kept iteration (metrics.json final_iteration)")
    p.add_argument("--method", help="default: the method with the lowest kept e_rms")
    p.add_argument("--fmi-version", type=int, default=2, choices=(2, 3), help="of an exported FMU")
    p.add_argument("--out", help="output file (default RUN_DIR/export/METHOD_iter_NNN.EXT)")
    p.set_defaults(func=_cmd_export)
    p = sub.add_parser("sweep", help="run a scenario over a grid or a seeded sample of overrides, on Dask")
    from .tools.sweep import add_arguments as _sweep_arguments
    _sweep_arguments(p)
    p.set_defaults(func=_cmd_sweep)
    p = sub.add_parser("trial", help="learn on a real stage trial by trial from recorded files "
                                     "(start | update | status | excite)")
    from .trial.session import add_arguments as _trial_arguments
    _trial_arguments(p)
    p.set_defaults(func=_cmd_trial)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="reflearn", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _run_commands(sub)
    _tool_commands(sub)
    args = parser.parse_args(argv)
    from .dnn.network import ModelError
    from .fmi.component import FmuError
    from .scenario import ScenarioError
    try:
        return args.func(args)
    except (ScenarioError, FmuError, ModelError, FileNotFoundError) as e:
        print(f"reflearn {args.command}: error: {e}", file=sys.stderr)
        return 1
    except BrokenPipeError:     # `reflearn info ... | head`
        return 0
    except KeyboardInterrupt:
        print("reflearn: interrupted; finished iterations are on disk", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
