"""The master: runs a scenario's methods, iteration by iteration, on the plant FMU.

For each method: the generator turns x_d into the first command; for j = 1..N the plant
is reset and stepped through the whole trajectory, the iteration is written to disk
with its metrics (Eqs. 39-42), and the learner computes the next command. A method
stops early when e_rms falls below the scenario's threshold (Section 5.3 iii) or when
its learner gives up; the best reference so far is kept either way.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from . import checkpoint, fmubuild
from .components import IdentityGenerator, IterationRecord, LearningStopped, NoLearner
from .fmu import FmuComponent, FmuError, VariableMap
from .metrics import tracking_metrics
from .results import RunFolder, read_signals, write_json, write_signals
from .scenario import ScenarioError, digest
from .trajectories import NurbsSpec, random_nurbs


def resolve_fmu(spec: str, fmi_version: int = 2) -> Path:
    if spec.startswith("bundled:"):
        return fmubuild.bundled_fmu(spec.split(":", 1)[1], fmi_version)
    return Path(spec)


def make_plant(plant: dict | None, extra_parameters: dict | None = None, file="<scenario>") -> FmuComponent:
    if plant is None:
        raise ScenarioError(file, "plant", "this scenario drives a real stage through [trial] and names no plant "
                            "FMU: use `reflearn trial`, or add a [plant] section to simulate the stage")
    names = {sig: e["name"] for sig, e in plant["map"].items()}
    scales = {sig: e["scale"] for sig, e in plant["map"].items() if "scale" in e}
    params = {**plant["parameters"], **(extra_parameters or {})}
    path = resolve_fmu(plant["fmu"], plant["fmi_version"])
    isolate = plant.get("isolate", "auto") == "on" or (plant.get("isolate", "auto") == "auto"
                                                        and not plant["fmu"].startswith("bundled:"))
    try:
        if isolate:
            from .isolation import IsolatedFmu
            return IsolatedFmu(path, VariableMap(names, scales), params, step=plant["step"] or None,
                               step_timeout=plant["step_timeout"], iteration_timeout=plant["iteration_timeout"])
        return FmuComponent(path, VariableMap(names, scales), params, step=plant["step"] or None)
    except FmuError as e:
        raise ScenarioError(file, "plant", str(e)) from None


def make_trajectory(traj: dict, step: float, file="<scenario>") -> tuple[np.ndarray, np.ndarray]:
    if traj["kind"] == "nurbs":
        spec = NurbsSpec(seed=traj["seed"], duration=traj["duration"], sample_time=step, low=traj["low"],
                         high=traj["high"], max_speed=traj["max_speed"], dt_min=traj["dt_min"], dt_max=traj["dt_max"])
        return random_nurbs(spec)
    path = Path(traj["file"])
    try:
        data = read_signals(path)
    except (OSError, ValueError) as e:
        raise ScenarioError(file, "trajectory.file", f"cannot read {path}: {e}") from None
    if "time" not in data or "x_d" not in data:
        raise ScenarioError(file, "trajectory.file", f"{path} needs columns 'time' and 'x_d'")
    t = np.arange(0, data["time"][-1] - data["time"][0] + step / 2, step)
    return t, np.interp(t + data["time"][0], data["time"], data["x_d"])


def make_generator(method: dict, resolved: dict, plant: FmuComponent, file):
    kind = method["generator"]
    if kind == "identity":
        return IdentityGenerator()
    if kind == "dnn":
        from .dnn import DnnGenerator, ensure_model
        return DnnGenerator(ensure_model(resolved, method, plant))
    if kind == "forward_dnn":
        from .dnn import ForwardDnnGenerator, ensure_model
        return ForwardDnnGenerator(ensure_model(resolved, method, plant, kind="forward"))
    if kind == "fmu":
        from .components import FmuGenerator
        comp = FmuComponent(method["generator_fmu"], inputs=("x_d",), outputs=("x_r",), required=("x_d", "x_r"),
                            step=plant.step)
        return FmuGenerator(comp)
    raise ScenarioError(file, "method.generator", f"unknown generator {kind!r}")


def make_learner(method: dict, step: float, file):
    kind, opts = method["learner"], dict(method["learner_options"])
    try:
        if kind == "none":
            return NoLearner()
        if kind == "rbfnn":
            from .rbfnn import RbfnnLearner
            return RbfnnLearner(sample_time=step, **opts)
        if kind in ("ilc_uff", "ilc_reference"):
            from .ilc import IlcLearner
            return IlcLearner(target="u_ff" if kind == "ilc_uff" else "x_r", sample_time=step, **opts)
    except (TypeError, ValueError) as e:
        raise ScenarioError(file, "method.learner_options", f"method {method['name']}: {e}") from None
    raise ScenarioError(file, "method.learner", f"unknown learner {kind!r}")


class Progress:
    """One line per iteration; a tqdm bar when the output is a terminal."""

    def __init__(self, total: int, label: str, quiet: bool):
        self.quiet = quiet
        self.bar = None
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=label, unit="iter", leave=True)
        self.label = label

    def update(self, j: int, m: dict, seconds: float):
        msg = f"e_rms={m['e_rms']:.4g} um e_max={m['e_max']:.4g} um"
        if self.bar:
            self.bar.set_postfix_str(msg)
            self.bar.update(1)
        elif not self.quiet:
            print(f"  {self.label} iteration {j}: {msg} ({seconds:.2f} s)", file=sys.stderr, flush=True)

    def close(self):
        if self.bar:
            self.bar.close()


def run_method(method: dict, resolved: dict, folder: RunFolder, metrics: dict, t, x_d, plant: FmuComponent,
               file, quiet=False, resume=False) -> dict:
    run = resolved["run"]
    n_iter = method["iterations"] or run["iterations"]
    name = method["name"]
    saved = checkpoint.load(folder, name) if resume else None
    if saved and saved["entry"]["status"] in ("done", "converged", "stopped"):
        metrics["methods"][name] = saved["entry"]          # finished before the interruption
        folder.write_metrics(metrics)
        return saved["entry"]
    entry = metrics["methods"].setdefault(name, {"iterations": [], "status": "running"})
    generator = make_generator(method, resolved, plant, file)
    if getattr(generator, "model_dir", None):
        entry["model"] = str(Path(generator.model_dir).resolve())
        if method.get("model_mismatch"):
            entry["model_mismatch"] = method.pop("model_mismatch")
    learner = make_learner(method, plant.step, file)
    t0 = time.perf_counter()
    first = generator.generate(t, x_d)
    entry["generator_seconds"] = time.perf_counter() - t0
    if first.u_ff is not None and "u_ff" not in plant.inputs:
        raise ScenarioError(file, "plant.map.u_ff", f"method {name} needs a u_ff input, and the plant has none")
    command = learner.start(t, x_d, first)
    progress = Progress(n_iter, name, quiet)
    best = None
    start = 1
    if saved:
        entry = metrics["methods"][name] = saved["entry"]
        learner.set_state(saved["learner"])
        command, best, start = saved["command"], saved["best"], saved["iteration"] + 1
        if not quiet:
            print(f"  {name}: resuming after iteration {saved['iteration']}", file=sys.stderr)
    fresh_noise = run["fresh_noise"] and "noise_seed" in plant.variables
    try:
        for j in range(start, n_iter + 1):
            t1 = time.perf_counter()
            inputs = {"x_r": command.x_r}
            if command.u_ff is not None:
                inputs["u_ff"] = command.u_ff
            violation = plant.range_violation(inputs)
            if violation:
                raise LearningStopped(f"iteration {j}: {violation}")
            seed = noise_seed_for(plant.parameters, plant.variables, j) if fresh_noise else None
            out = plant.simulate(inputs, overrides=None if seed is None else {"noise_seed": seed})
            m = tracking_metrics(out["x"], x_d)
            folder.write_iteration(name, j, t, x_d, command.x_r, command.u_ff, out["x"])
            entry["iterations"].append(m)
            entry.setdefault("iteration_seconds", []).append(time.perf_counter() - t1)
            if best is None or m["e_rms"] < best[1]["e_rms"]:
                best = (j, m, command)
            entry["final_iteration"] = best[0]
            folder.write_metrics(metrics)
            progress.update(j, m, time.perf_counter() - t1)
            if run["threshold"] > 0 and m["e_rms"] < run["threshold"]:
                entry["status"] = "converged"
                entry["message"] = f"e_rms {m['e_rms']:.4g} um below the threshold {run['threshold']:g} um at iteration {j}"
                entry["final_iteration"] = j
                best = (j, m, command)
                break
            if j < n_iter:
                command = learner.update(IterationRecord(j, t, x_d, command.x_r, command.u_ff, out["x"], m))
                entry["iteration_seconds"][-1] = time.perf_counter() - t1     # plant, results and learner
                checkpoint.save(folder, name, j, entry, learner.state(), command, best)
        else:
            entry["status"] = "done"
    except LearningStopped as e:
        entry["status"] = "stopped"
        kept = f"kept the reference of iteration {best[0]} (e_rms {best[1]['e_rms']:.4g} um)" if best else "nothing ran"
        entry["message"] = f"{e}; {kept}"
    except FmuError as e:
        entry["status"] = "failed"
        kept = f"; kept the reference of iteration {best[0]}" if best else ""
        entry["message"] = (f"plant failed in iteration {len(entry['iterations']) + 1}: {e}{kept}; "
                            f"`reflearn run SCENARIO --resume {folder.root}` retries from there")
        print(f"reflearn: {name}: {entry['message']}", file=sys.stderr)
    finally:
        progress.close()
    folder.write_metrics(metrics)
    if best is None:
        return entry
    j, m, cmd = best
    write_signals(folder.method_dir(name) / "final_reference.csv",
                  {"time": t, "x_r": cmd.x_r, "u_ff": np.zeros_like(t) if cmd.u_ff is None else cmd.u_ff})
    folder.write_metrics(metrics)
    if entry["status"] != "failed":     # a failed iteration is retried on resume from the last checkpoint
        checkpoint.save(folder, name, len(entry["iterations"]), entry, learner.state(), cmd, best)
    return entry


def run_scenario(resolved: dict, file="<scenario>", quiet=False, resume=False) -> Path:
    """Run every method of a resolved scenario; returns the run folder.

    resume: continue the run in resolved["run"]["out"] from its last finished iteration,
    after checking that neither the scenario nor an FMU changed."""
    from .report import write_report
    folder = RunFolder(resolved["run"]["out"], resolved["run"]["signals"])
    base_plant = make_plant(resolved["plant"], file=file)
    identity = checkpoint.run_identity(resolved, [base_plant.path] + [
        Path(m["generator_fmu"]) for m in resolved["method"] if m["generator"] == "fmu"])
    if resume:
        checkpoint.check_identity(folder, identity, file)
        for stale in folder.root.rglob(".*.tmp"):     # writes cut short by the interruption
            stale.unlink(missing_ok=True)
    else:
        checkpoint.write_identity(folder, identity)
    write_json(folder.root / "scenario.json", resolved)
    t, x_d = make_trajectory(resolved["trajectory"], base_plant.step, file)
    noise = {**_start_values(base_plant), **resolved["plant"]["parameters"]}.get("noise_rms")
    metrics = {"name": resolved["run"]["name"], "description": resolved["run"]["description"],
               "scenario_sha256": digest(resolved), "plant": str(base_plant.path.name), "step": base_plant.step,
               "samples": len(t), "noise_floor_rms": noise, "methods": {}}
    folder.write_metrics(metrics)
    for method in resolved["method"]:
        plant = base_plant if not method["parameters"] else make_plant(resolved["plant"], method["parameters"], file)
        run_method(method, resolved, folder, metrics, t, x_d, plant, file, quiet, resume)
        if plant is not base_plant:
            plant.close()
    base_plant.close()
    write_report(folder.root)
    return folder.root


def noise_seed_for(parameters: dict, variables: dict, j: int) -> int:
    """The sensor-noise seed of iteration j (run.fresh_noise): the configured seed (or the FMU's
    start value, or 1) + j - 1. Real sensor noise does not repeat between iterations."""
    start = variables["noise_seed"].start
    return int(float(parameters.get("noise_seed", start if start is not None else 1))) + j - 1


def _start_values(plant: FmuComponent) -> dict:
    out = {}
    for v in plant.md.modelVariables:
        if v.causality == "parameter" and v.start is not None:
            try:
                out[v.name] = float(v.start)
            except ValueError:
                pass
    return out
