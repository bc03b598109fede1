"""`reflearn validate`: can this vendor FMU be driven by the learners, and if not, why.

Checks, in order, each pass / warn / fail with a one-line reason and a fix where it fails:
the archive (before anything is extracted), the model description (fmpy's validation),
FMI version and co-simulation, a binary for this platform, the mapped interface (x_r, x
and the optional u_ff and d), then the behaviour, in a child process (reflearn.tools.probe), so
that a crash, a hang or an exit() in the vendor's binary is a failed check, not a dead
validator. The verdict lists the methods the FMU supports and the scenario snippet.
"""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import fmpy
from fmpy import read_model_description

from ..axes import axis_signals, renaming
from ..fmi.archive import UnsafeArchive, check_archive, safe_extract
from ..fmi.component import FmuError, VariableMap, connect_signal
from .. import registry, scenario
from ..fmi.isolation import MEMORY_LIMIT, IsolatedFmu, extraction_dir, limit_child
from ..ident.experiment import identify_plant
from ..scenario import ScenarioError

PASS, WARN, FAIL = "pass", "warn", "fail"
METHODS = {  # method -> signals it needs
    "Offline-DNN": ("x_r", "x"), "online RBFNN": ("x_r", "x"), "hybrid": ("x_r", "x"),
    "ILC (x_r)": ("x_r", "x"), "ILC (u_ff)": ("x_r", "x", "u_ff"), "Forward-DNN": ("x_r", "x", "u_ff"),
}


@dataclass
class Check:
    name: str
    status: str
    reason: str
    fix: str = ""


@dataclass
class Report:
    fmu: str
    checks: list = field(default_factory=list)
    behaviour: dict = field(default_factory=dict)
    identified: dict = field(default_factory=dict)     # --identify: the x_r -> x model and the predictions
    methods: list = field(default_factory=list)
    snippet: str = ""

    @property
    def ok(self) -> bool:
        return all(c.status != FAIL for c in self.checks)

    def add(self, *args, **kw) -> Check:
        c = Check(*args, **kw)
        self.checks.append(c)
        return c

    def to_json(self) -> dict:
        return {"fmu": self.fmu, "driveable": self.ok, "checks": [asdict(c) for c in self.checks],
                "behaviour": self.behaviour, "identified": self.identified, "methods": self.methods,
                "snippet": self.snippet}


def _archive_checks(rep: Report, path: Path) -> Path | None:
    if not path.exists():
        rep.add("archive", FAIL, f"{path} does not exist")
        return None
    try:
        names = check_archive(path)
        unzipped = safe_extract(path, extraction_dir())      # removed again by safe_extract if it fails
    except UnsafeArchive as e:
        rep.add("archive", FAIL, str(e), "ask the vendor for an archive whose entries stay inside the FMU")
        return None
    rep.add("archive", PASS, f"zip with {len(names)} entries, all inside the extraction folder")
    return unzipped


def _description_checks(rep: Report, path: Path, unzipped: Path):
    try:
        md = read_model_description(str(unzipped), validate=False)
    except Exception as e:
        rep.add("model description", FAIL, f"modelDescription.xml cannot be read: {e}",
                "the file must be well-formed XML following the FMI schema")
        return None
    try:
        problems = fmpy.validation.validate_fmu(str(path))
    except Exception as e:   # fmpy raises on some malformed files instead of listing them
        problems = [str(e)]
    if problems:
        rep.add("model description", FAIL, f"fmpy validate: {len(problems)} problem(s): " + "; ".join(problems[:5]),
                "fix the model description (see `fmpy validate FMU`)")
    else:
        rep.add("model description", PASS, "fmpy validate finds no problem")
    if md.fmiVersion not in ("2.0", "3.0"):
        rep.add("FMI version", FAIL, f"FMI {md.fmiVersion}; FMI 2.0 or 3.0 is needed", "export the FMU as FMI 2.0 or 3.0")
        return None
    rep.add("FMI version", PASS, f"FMI {md.fmiVersion}")
    if md.coSimulation is None:
        rep.add("co-simulation", FAIL, "the FMU supports model exchange only", "export it for co-simulation")
        return None
    rep.add("co-simulation", PASS, f"model identifier {md.coSimulation.modelIdentifier}")
    folder = fmpy.platform if md.fmiVersion == "2.0" else fmpy.platform_tuple
    binary = unzipped / "binaries" / folder / (md.coSimulation.modelIdentifier + fmpy.sharedLibraryExtension)
    if binary.exists():
        rep.add("binary", PASS, f"binaries/{folder}/{binary.name}")
    elif (unzipped / "sources").is_dir():
        rep.add("binary", FAIL, f"no binary for {folder}, but the FMU has sources",
                f"build one with `fmpy compile {path}` and validate again")
    else:
        rep.add("binary", FAIL, f"no binary for {folder} and no sources", f"ask the vendor for a {folder} binary")
    return md


def _interface_checks(rep: Report, md, varmap: VariableMap, fmu_name: str) -> dict:
    variables = {v.name: v for v in md.modelVariables}
    found = {}
    for sig, causality, needed in (("x_r", ("input",), True), ("x", ("output",), True),
                                   ("u_ff", ("input",), False), ("d", ("input",), False)):
        try:
            m = connect_signal(variables, varmap, sig, causality, fmu_name, required=needed)
        except FmuError as e:
            rep.add(f"signal {sig}", FAIL, str(e).split(": ", 1)[1],
                    f"map it with --map {sig}=NAME (and a scale with --scale {sig}=FACTOR if its unit is not declared)")
            continue
        if m is None:
            need = {"u_ff": "the ILC (u_ff) and Forward-DNN baselines need it",
                    "d": "disturbance studies need it"}[sig]
            rep.add(f"signal {sig}", WARN, f"absent (no variable {varmap.variable(sig)!r}): {need}")
            continue
        found[sig] = m
        rep.add(f"signal {sig}", PASS, f"{m.variable} ({m.causality}), value_fmu = value_ours * {m.scale:g}")
    return found


def _step_check(rep: Report, md, step: float | None) -> None:
    default = md.defaultExperiment.stepSize if md.defaultExperiment else None
    if step is not None and not step > 0:
        rep.add("step size", FAIL, f"--step {step:g}: it must be > 0", "give the communication step in seconds")
    elif step is None and default is None:
        rep.add("step size", FAIL, "the FMU has no DefaultExperiment stepSize",
                "give the communication step with --step SECONDS (plant.step in a scenario)")
    else:
        rep.add("step size", PASS, f"{step:g} s (--step)" if step is not None else f"{float(default):g} s (DefaultExperiment)")


def _probe_child(path: Path, found: dict, timeout: float, unzipdir: Path,
                 step: float | None = None, parameters: dict | None = None) -> subprocess.CompletedProcess:
    """The probe in a child limited as every untrusted FMU's (isolation.limit_child), time-limited, extracting
    into unzipdir (which validate removes whatever happens); the FMU with `parameters` (a scenario's)."""
    args = [sys.executable, "-m", "reflearn.tools.probe", str(path), "--unzipdir", str(unzipdir)]
    args += ["--step", repr(step)] if step else []
    for name, value in (parameters or {}).items():
        args += ["--param", f"{name}={json.dumps(value)}"]
    for sig, m in found.items():
        args += ["--map", f"{sig}={m.variable}", "--scale", f"{sig}={m.scale!r}"]
    parent = os.getpid()
    return subprocess.run(args, capture_output=True, text=True, errors="replace", timeout=timeout,
                          env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},     # within the memory limit
                          preexec_fn=lambda: limit_child(MEMORY_LIMIT, parent))


def _behaviour(rep: Report, path: Path, found: dict, timeout: float, unzipdir: Path, step: float | None = None,
               parameters: dict | None = None) -> None:
    """The probe's answers on the FMU, judged; the probe runs in _probe_child."""
    try:
        proc = _probe_child(path, found, timeout, unzipdir, step, parameters)
    except subprocess.TimeoutExpired as e:
        last = _last_phase(e.stderr)
        rep.add("behaviour", FAIL, f"no answer within {timeout:g} s during '{last}' (doStep hangs?)",
                "check the FMU outside the learners; a doStep must return")
        return
    last = _last_phase(proc.stderr)
    if proc.returncode < 0:
        name = signal.Signals(-proc.returncode).name
        rep.add("behaviour", FAIL, f"the FMU crashed ({name}) during '{last}'", "report the crash to the vendor")
        return
    out = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not out:
        rep.add("behaviour", FAIL, f"the FMU ended the process (exit status {proc.returncode}) during '{last}'",
                "an FMU must not call exit(); report it to the vendor")
        return
    res = json.loads(out[-1])
    if "error" in res and "NaN or Inf" in res["error"]:
        rep.add("finite outputs", FAIL, res["error"].split(": ", 2)[-1], "report it to the vendor")
        return
    if "error" in res:
        rep.add("behaviour", FAIL, f"during '{last}': {res['error']}", _fmu_log(proc.stderr))
        return
    rep.behaviour = res
    if not res["finite"]:
        rep.add("finite outputs", FAIL, "the position output is NaN or Inf", "report it to the vendor")
        return
    rep.add("finite outputs", PASS, "finite on a step and a sine")
    if res["max_abs_output"] > 100:
        rep.add("stable loop", FAIL, f"|x| reaches {res['max_abs_output']:.3g} um for a 5 um sine: unstable",
                "the stage's own controller must be stable before a reference can be learned")
        return
    rep.add("stable loop", PASS, f"|x| stays below {res['max_abs_output']:.3g} um")
    g = res["static_gain"]
    if abs(g - 1) > 0.1:
        rep.add("tracking", FAIL, f"static gain {g:.3g} (expected near 1)",
                "check the unit scale of x_r and x in the map (--scale)")
    else:
        rep.add("tracking", PASS, f"static gain {g:.4f}, sine error {res['sine_error_rms']:.3g} um rms")
    tol = 6 * res["measured_noise_rms"] + 1e-12
    if res["repeat_max_diff"] > tol:
        rep.add("repeatable", FAIL, f"two identical runs differ by {res['repeat_max_diff']:.3g} um "
                f"(noise {res['measured_noise_rms']:.3g} um)", "the online learner needs the same response to the same input")
    else:
        rep.add("repeatable", PASS, f"identical runs differ by {res['repeat_max_diff']:.3g} um")
    if res["initial_output"] != res["reset_initial_output"]:
        rep.add("reset", FAIL, "reset does not return the FMU to its initial output", "fmi2Reset must restore the start")
    else:
        rep.add("reset", PASS, "reset returns it to its initial state")
    bw = f"{res['bandwidth_hz']:.0f} Hz" if res["bandwidth_hz"] else "unknown"
    delay = f"{res['delay_s'] * 1e3:.2f} ms" if res["delay_s"] is not None else "unknown"
    rep.add("measured", PASS, f"sample time {res['sample_time']:g} s, bandwidth about {bw}, delay {delay}, "
            f"noise {res['measured_noise_rms'] * 1e3:.2g} nm rms")


def _fmu_log(stderr: str) -> str:
    """The FMU's last log lines (component.log_message writes them to the probe's stderr), as a hint."""
    lines = [line for line in (stderr or "").splitlines() if line.startswith("[")][-3:]
    return "the FMU's log: " + " | ".join(lines) if lines else "the FMU logged nothing (try its own log settings)"


def _last_phase(stderr) -> str:
    if isinstance(stderr, bytes):
        stderr = stderr.decode(errors="replace")
    phases = [line[7:] for line in (stderr or "").splitlines() if line.startswith("phase: ")]
    return phases[-1] if phases else "start"


def _predicted(channels: dict, resolved: scenario.Scenario | None) -> dict:
    """label -> the prediction (registry.LearnerEntry.predict) of every registered learner that has one, with its
    defaults (label: the learner's name), and of each method of `resolved` whose learner has one, with the
    method's options (label "method NAME"); {"predicted": "unknown", "reason": ...} where it cannot be made."""
    todo = [(name, name, {}) for name, entry in registry.LEARNERS.items() if entry.predict is not None]
    for m in resolved.methods if resolved is not None else ():
        entry = registry.LEARNERS.get(m.learner)
        if entry is not None and entry.predict is not None:
            todo.append((f"method {m.name}", m.learner, dict(m.learner_options)))
    out = {}
    for label, name, options in todo:
        try:
            c = registry.learner(name).prediction(channels, options)
        except (ValueError, TypeError) as e:        # a channel not identified, an option the learner refuses
            out[label] = {"learner": name, "predicted": "unknown", "reason": str(e)}
            continue
        out[label] = {"learner": name, **{k: c[k] for k in ("max_factor", "at_hz", "predicted")}}
    return out


def _predictions(rep: Report, path: Path, found: dict, step: float | None, timeout: float,
                 parameters: dict | None = None, resolved: scenario.Scenario | None = None) -> None:
    """Identify the FMU's loop x_r -> x (and u_ff -> x where u_ff is mapped) in a child process, as every check
    that runs its code, with `parameters` (a scenario's [plant] parameters: the loop the scenario will run) and
    the [identify] options and trajectory range of `resolved` (the defaults without one), and predict which
    learners converge on it: max |Q(1 - L G)| of each (_predicted)."""
    options = resolved if resolved is not None else scenario.parse({"run": {"name": "validate"}})
    varmap = VariableMap({s: m.variable for s, m in found.items()}, {s: m.scale for s, m in found.items()})
    inputs = ("x_r", "u_ff") if "u_ff" in found else ("x_r",)
    plant = IsolatedFmu(path, varmap, dict(parameters or {}), inputs=inputs, outputs=("x",), step=step,
                        iteration_timeout=timeout)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            models, _ = identify_plant(plant, options, Path(tmp))
            channels = {ch: model for ch, (model, _) in models.items()}
            g = channels["x_r"]
            rep.identified = {**g.summary(), "parameters": dict(parameters or {}),
                              "predicted": _predicted(channels, resolved)}
    except (FmuError, ScenarioError, ValueError) as e:
        rep.add("identification", FAIL, f"the identification run failed: {e}", "run `reflearn identify` with a scenario")
        return
    finally:
        plant.close()
    with_params = f" (with {', '.join(f'{k} = {v}' for k, v in parameters.items())})" if parameters else ""
    peak_f, peak_db = rep.identified.get("peak_hz"), rep.identified.get("peak_db")
    peak = f", peak {peak_db:+.1f} dB at {peak_f:.0f} Hz" if peak_f and peak_db and math.isfinite(peak_db) else ""
    verdicts = "; ".join(f"{k}: {v['predicted']} (max {v['max_factor']:.3g} at {v['at_hz']:.0f} Hz)" if "max_factor" in v
                         else f"{k}: unknown ({v['reason']})" for k, v in rep.identified["predicted"].items())
    rep.add("identification", PASS, f"x_r -> x{with_params}: bandwidth {g.bandwidth():.1f} Hz{peak}, delay "
            f"{g.delay()} samples, DC gain {g.dc_gain:.3f}; {verdicts}")


def validate(path: str | Path, names: dict | None = None, scales: dict | None = None, timeout: float = 60.0,
             step: float | None = None, identify: bool = False, parameters: dict | None = None,
             resolved: scenario.Scenario | None = None) -> Report:
    """The checks of the module's docstring. parameters: the FMU's parameters for the behaviour checks and the
    identification (`--scenario`: the scenario's [plant] parameters); resolved: that scenario, whose [identify]
    options and trajectory range the identification uses and whose methods are predicted too."""
    path = Path(path)
    rep = Report(fmu=str(path))
    varmap = VariableMap(names or {}, scales or {})
    unzipped = _archive_checks(rep, path)
    if unzipped is None:
        return rep
    try:
        md = _description_checks(rep, path, unzipped)
        found = _interface_checks(rep, md, varmap, path.name) if md is not None else {}
        if md is not None:
            _step_check(rep, md, step)
        if rep.ok:
            _behaviour(rep, path, found, timeout, unzipped, step, parameters)
        if rep.ok and identify:
            _predictions(rep, path, found, step, timeout, parameters, resolved)
    finally:
        shutil.rmtree(unzipped, ignore_errors=True)
    if rep.ok:
        rep.methods = [m for m, sigs in METHODS.items() if all(s in found for s in sigs)]
        stem = "".join(ch if ch.isalnum() else "_" for ch in path.stem)
        lines = ["[run]", f'name = "{stem}"', "iterations = 10", "", "[plant]", f'fmu = "{path.resolve()}"', "",
                 "[plant.map]"]
        for sig, m in found.items():
            scale = varmap.scales.get(sig)
            lines.append(f'{sig} = {{ name = "{m.variable}", scale = {scale!r} }}' if scale else f'{sig} = "{m.variable}"')
        # the combined method (docs/method.md): the loop identified once, inverted, then norm-optimal ILC with Q
        # chosen from it; the paper's online RBFNN beside it
        lines += ["", "[[method]]", 'name = "Combined"', 'generator = "linear_inverse"', 'learner = "ilc_norm_optimal"',
                  "", "[[method]]", 'name = "Online-RBFNN"', 'learner = "rbfnn"']
        if step is not None:
            lines.insert(lines.index("[plant.map]") - 1, f"step = {step!r}")
        rep.snippet = "\n".join(lines) + "\n"
    return rep


def format_report(rep: Report) -> str:
    mark = {PASS: "pass", WARN: "WARN", FAIL: "FAIL"}
    lines = [f"reflearn validate {rep.fmu}"]
    for c in rep.checks:
        lines.append(f"  [{mark[c.status]}] {c.name}: {c.reason}")
        if c.fix and c.status == FAIL:
            lines.append(f"         fix: {c.fix}")
    if rep.ok:
        lines += ["", f"Verdict: can be driven. Supported: {', '.join(rep.methods)}.",
                  "Scenario snippet:", "", rep.snippet]
    else:
        lines += ["", "Verdict: cannot be driven as it is (see the failed checks)."]
    return "\n".join(lines)


_SIGNAL_IN_TEXT = re.compile(r"(signal |--map |--scale |plant\.map\.)(x_r|x_true|u_ff|x|u|d)\b")


def for_axis(rep: Report, signals) -> Report:
    """A single-axis report of one axis of a scan, in that axis's names (signal y, --map y=..., plant.map.u_ff_y),
    and its snippet as the [plant.map] lines of that axis (a scan scenario takes those of every axis)."""
    names = renaming(axis_signals("x", False), signals)
    rename = lambda text: _SIGNAL_IN_TEXT.sub(lambda m: m.group(1) + names[m.group(2)], text)
    checks = [Check(rename(c.name), c.status, rename(c.reason), rename(c.fix)) for c in rep.checks]
    lines = rep.snippet.splitlines()
    if "[plant.map]" in lines:
        start = lines.index("[plant.map]") + 1
        end = next((i for i in range(start, len(lines)) if not lines[i].strip()), len(lines))
        lines = [names.get(ln.split(" = ", 1)[0], ln.split(" = ", 1)[0]) + " = " + ln.split(" = ", 1)[1]
                 for ln in lines[start:end]]
    return Report(rep.fmu, checks, rep.behaviour, rep.identified, rep.methods, "\n".join(lines) + "\n" if lines else "")
