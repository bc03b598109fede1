"""Issue 17: the holes found by attacking `reflearn run` and `reflearn validate`, each closed.

Every test runs the real command in a subprocess (its own TMPDIR, so leftover extraction
folders show) and asserts the exit code, the one-line message on stderr (no traceback) and
that nothing already computed was lost: the run folder it was pointed at is unchanged, or
the other methods' results are all there.
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from reflearn.fmi.build import build_folder
from reflearn.fmi.isolation import PREFIX
from reflearn.results import RunFolder
from reflearn.trial.state import folder_digest

BROKEN = Path(__file__).parent / "broken_fmus"
BASE = """
[run]
name = "h"
iterations = 2
[trajectory]
duration = 0.3
[[method]]
name = "PID"
"""


@pytest.fixture(scope="module")
def broken(tmp_path_factory):
    out = tmp_path_factory.mktemp("broken")
    names = ("SegfaultStage", "HangStage", "HogStage", "StdoutStage", "LogFloodStage", "SegfaultGenerator",
             "ExitGenerator", "HangGenerator", "FaultyLearner")
    return {name: build_folder(BROKEN / name, out, (2,))[0] for name in names}


class Env:
    """A working folder with its own TMPDIR; runs `python -m reflearn.cli ARGS` there."""

    def __init__(self, root: Path):
        self.root, self.tmp = root, root / "tmp"
        self.tmp.mkdir()

    def env(self):
        return {**os.environ, "TMPDIR": str(self.tmp)}

    def start(self, *args, preexec=None):
        return subprocess.Popen([sys.executable, "-m", "reflearn.cli", *map(str, args)], cwd=self.root,
                                env=self.env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=preexec)

    def cli(self, *args, timeout=240, preexec=None):
        p = self.start(*args, preexec=preexec)
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            raise
        return p.returncode, out, err

    def scenario(self, text: str, name="s.toml") -> Path:
        path = self.root / name
        path.write_text(text)
        return path

    def leftovers(self) -> list[str]:
        """What reflearn left in the temporary folder (extracted FMUs)."""
        return sorted(p.name for p in self.tmp.iterdir() if p.name.startswith("reflearn"))


def one_line(err: str, *words) -> str:
    """stderr is one error line (no traceback) holding every word."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err and len(lines) == 1, err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def env(fmus, tmp_path):
    return Env(tmp_path)


@pytest.fixture(scope="module")
def finished(fmus, tmp_path_factory):
    """A finished two-iteration run folder: what an attack must leave as it was."""
    e = Env(tmp_path_factory.mktemp("finished"))
    rc, _, err = e.cli("run", e.scenario(BASE), "--quiet", "--out", "done")
    assert rc == 0, err
    return e.root / "done"


@pytest.fixture
def done(finished, env):
    shutil.copytree(finished, env.root / "done")
    return env.root / "done"


# ---- 3: every number of a scenario finite and within its range ----
@pytest.mark.parametrize("key,value", [("plant.step_timeout", "nan"), ("plant.iteration_timeout", "nan"),
                                       ("trajectory.duration", "nan"), ("trajectory.duration", "inf"),
                                       ("trajectory.duration", "1e300"), ("plant.step", "nan"),
                                       ("plant.step", "1e300"), ("trajectory.seed", "-1"),
                                       ("run.iterations", "1000000000"), ("trajectory.dt_min", "0")])
def test_3_a_number_out_of_range_is_refused_in_one_line(env, done, key, value):
    before = folder_digest(done)
    rc, _, err = env.cli("run", env.scenario(BASE), "--out", done, "--set", f"{key}={value}")
    assert rc == 1
    one_line(err, "s.toml", key, "must be a finite number in [")
    assert folder_digest(done) == before


def test_3_a_step_that_makes_too_many_samples_is_refused(env, done):
    before = folder_digest(done)
    rc, _, err = env.cli("run", env.scenario(BASE), "--out", done, "--set", "plant.step=1e-12")
    assert rc == 1
    one_line(err, "trajectory.duration", "samples, expected 100 to 10000000")
    assert folder_digest(done) == before


# ---- 2: bundled: names no path ----
def test_2_a_bundled_name_with_a_path_is_refused(env, broken):
    shutil.copy(broken["SegfaultStage"], env.root / "Bad_fmi2.fmu")     # what the path leads to: run in-process
    spec = "bundled:" + "../" * 30 + str(env.root.relative_to("/")) + "/Bad"
    rc, _, err = env.cli("run", env.scenario(BASE + f'[plant]\nfmu = "{spec}"\nparameters = {{ fault = 2 }}\n'))
    assert rc == 1
    one_line(err, "plant.fmu", "a bundled FMU is named by a bare name")
    assert not (env.root / "results").exists()


# ---- 6: names safe and distinct as folders ----
@pytest.mark.parametrize("methods,words", [
    (["A B", "A_B"], "would share the folder 'a_b'"), ([".."], "not a safe folder name"),
    (["checkpoint"], "a folder the run itself writes")])
def test_6_method_names_that_would_clash_as_folders_are_refused(env, done, methods, words):
    text = BASE.replace('[[method]]\nname = "PID"\n', "".join(f'[[method]]\nname = "{m}"\n' for m in methods))
    before = folder_digest(done)
    rc, _, err = env.cli("run", env.scenario(text), "--out", done / "sub")
    assert rc == 1
    one_line(err, "method.name", words)
    assert folder_digest(done) == before and sorted(os.listdir(env.root)) == ["done", "s.toml", "tmp"]


def test_6_a_run_name_with_a_path_is_refused(env):
    rc, _, err = env.cli("run", env.scenario(BASE.replace('name = "h"', 'name = "../../escape"')))
    assert rc == 1
    one_line(err, "run.name", "not a safe folder name")
    assert sorted(os.listdir(env.root)) == ["s.toml", "tmp"]


# ---- 5: checkpoints carry digests ----
def _tamper(root: Path, how: str) -> None:
    meta = root / "checkpoint" / "PID.json"
    if how == "digit":
        meta.write_text(meta.read_text().replace('"iteration": 2', '"iteration": 1', 1))
    elif how == "truncated":
        meta.write_text(meta.read_text()[:40])
    elif how == "emptied":
        meta.write_text("")
    elif how == "pickle":
        arrays = root / "checkpoint" / json.loads(meta.read_text())["arrays"]
        arrays.write_bytes(b"\x80\x04\x95" + b"cos\nsystem\n(S'true'\ntR." + bytes(20))


@pytest.mark.parametrize("how", ["digit", "truncated", "emptied", "pickle"])
def test_5_a_changed_or_damaged_checkpoint_is_refused(env, done, how):
    _tamper(done, how)
    before = folder_digest(done)
    rc, _, err = env.cli("run", env.scenario(BASE), "--resume", done)
    assert rc == 1
    one_line(err, "PID", "checkpoint" if how in ("truncated", "emptied") else "does not match")
    assert folder_digest(done) == before


def test_5_arrays_of_a_later_iteration_left_by_a_crash_are_not_paired_with_the_json(env, done):
    """save writes the arrays under their iteration's name before the JSON naming them: a crash between
    the two leaves arrays the JSON does not name, and the resume uses the pair that belongs together."""
    stray = done / "checkpoint" / "PID" / "iter_003.npz"
    shutil.copy(done / "checkpoint" / json.loads((done / "checkpoint" / "PID.json").read_text())["arrays"], stray)
    stray.write_bytes(stray.read_bytes()[:-10])
    kept = json.loads((done / "metrics.json").read_text())["methods"]
    rc, _, err = env.cli("run", env.scenario(BASE), "--resume", done, "--quiet")
    assert rc == 0, err
    assert json.loads((done / "metrics.json").read_text())["methods"] == kept


# ---- 8: trajectory tables checked ----
CSVS = {"non-monotone": ("time,x_d\n" + "".join(f"{t},{t}\n" for t in (0, 0.2, 0.1, 0.3)), "not strictly increasing"),
        "descending": ("time,x_d\n" + "".join(f"{0.3 - i * 0.01},1\n" for i in range(31)), "not strictly increasing"),
        "nan": ("time,x_d\n0,0\n0.1,nan\n0.3,1\n", "x_d in data row 2 is not a finite number"),
        "one row": ("time,x_d\n0,1\n", "1 row(s)"), "header only": ("time,x_d\n", "time,x_d"),
        "too long": ("time,x_d\n0,0\n1e9,1\n", "expected 100 to 10000000"),
        "too short": ("time,x_d\n0,0\n0.001,1\n", "expected 100 to 10000000")}


@pytest.mark.parametrize("case", list(CSVS))
def test_8_a_bad_trajectory_table_is_refused(env, done, case):
    text, words = CSVS[case]
    (env.root / "x.csv").write_text(text)
    before = folder_digest(done)
    rc, _, err = env.cli("run", env.scenario(BASE.replace("duration = 0.3", 'kind = "csv"\nfile = "x.csv"')),
                         "--out", done)
    assert rc == 1
    line = one_line(err, "trajectory.file", "x.csv")
    assert words in line or case == "header only"
    assert folder_digest(done) == before


def test_8_and_7_a_device_as_trajectory_file_is_refused_at_once(env):
    t0 = time.monotonic()
    rc, _, err = env.cli("run", env.scenario(BASE.replace("duration = 0.3", 'kind = "csv"\nfile = "/dev/zero"')))
    assert rc == 1 and time.monotonic() - t0 < 60
    one_line(err, "trajectory.file", "/dev/zero: not a regular file")


# ---- 10, 11: one line and exit 1 for every expected error; --debug for the traceback ----
def test_10_a_scenario_that_is_not_utf8(env):
    path = env.root / "s.toml"
    path.write_bytes(BASE.encode() + b'description = "\xff\xfe"\n')
    rc, _, err = env.cli("run", path)
    assert rc == 1
    one_line(err, "s.toml", "not UTF-8")
    rc, _, err = env.cli("run", path, "--debug")
    assert rc == 1 and "Traceback" in err


def test_10_out_naming_an_existing_file(env):
    (env.root / "afile").write_text("keep me")
    rc, _, err = env.cli("run", env.scenario(BASE), "--out", "afile")
    assert rc == 1
    one_line(err, "afile", "not a folder")
    assert (env.root / "afile").read_text() == "keep me"


def _bad_crc(src: Path, dst: Path) -> Path:
    """The FMU with one byte of its model binary's compressed data changed (its CRC then fails)."""
    data = bytearray(src.read_bytes())
    with zipfile.ZipFile(src) as z:
        info = next(i for i in z.infolist() if i.filename.endswith(".so"))
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    data[start + info.compress_size // 2] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst


def test_10_an_fmu_with_a_bad_crc_leaves_nothing_extracted(env, fmus):
    bad = _bad_crc(fmus[2], env.root / "bad.fmu")
    rc, _, err = env.cli("run", env.scenario(BASE + '[plant]\nfmu = "bad.fmu"\n'), "--quiet", "--out", "r")
    assert rc == 1
    one_line(err, "bad.fmu", "cannot be extracted", "plant failed in iteration 1")
    assert env.leftovers() == []
    rc, out, err = env.cli("validate", bad)
    assert rc == 1 and "cannot be extracted" in out and "Traceback" not in err
    assert env.leftovers() == []


def _small_disk():
    import resource
    resource.setrlimit(resource.RLIMIT_FSIZE, (600_000, 600_000))     # a file may not grow beyond: a full disk


def test_10_a_full_disk_fails_the_method_in_one_line(env):
    rc, _, err = env.cli("run", env.scenario(BASE.replace("duration = 0.3", "duration = 2.0")), "--quiet",
                         "--out", "r", preexec=_small_disk)
    assert rc == 1
    one_line(err, "PID", "cannot write the results of iteration 1", "File too large", "iter_001.csv", "--resume r")
    entry = json.loads((env.root / "r" / "metrics.json").read_text())["methods"]["PID"]
    assert entry["status"] == "failed" and entry["iterations"] == []


@pytest.mark.parametrize("value", ["nan", "0", "inf"])
def test_10_validate_timeout_that_is_not_a_time_limit(env, fmus, value):
    rc, _, err = env.cli("validate", fmus[2], "--timeout", value)
    assert rc == 2 and "Traceback" not in err and "--timeout" in err


def test_11_nothing_ran_exits_1_and_metrics_are_json(env):
    """x_r scaled out of the plant's range at iteration 1 (nothing ran), and x scaled into overflow (Inf)."""
    rc, _, err = env.cli("run", env.scenario(BASE + '[plant.map]\nx = { name = "x", scale = 1e-300 }\n'),
                         "--out", "r", "--quiet")
    assert rc == 1
    one_line(err, "PID", "plant failed in iteration 1", "x in um overflows (e_rms = inf)")
    raw = (env.root / "r" / "metrics.json").read_text()
    assert "Infinity" not in raw and "NaN" not in raw
    assert json.loads(raw)["methods"]["PID"]["status"] == "failed"
    rc, _, err = env.cli("run", env.scenario(BASE + '[plant.map]\nx_r = { name = "x_r", scale = 1e6 }\n'),
                         "--out", "n", "--quiet")
    assert rc == 1
    one_line(err, "PID", "outside x_r's declared range", "nothing ran")
    assert json.loads((env.root / "n" / "metrics.json").read_text())["methods"]["PID"]["status"] == "failed"


def test_11_an_fmu_that_logs_bytes_that_are_not_utf8_and_closes_stdout(env, broken):
    """validate took the closed stdout for exit(); fmpy's logger callback printed a traceback."""
    rc, out, err = env.cli("validate", broken["StdoutStage"])
    assert rc == 0 and "exit" not in out and "Traceback" not in err, out + err
    rc, out, err = env.cli("run", env.scenario(BASE + f'[plant]\nfmu = "{broken["StdoutStage"]}"\n'), "--quiet",
                           "--out", "r")
    assert rc == 0 and "report:" in out
    one_line(err, "[WARNING] closing stdout \ufffd\ufffd now")
    assert len(json.loads((env.root / "r" / "metrics.json").read_text())["methods"]["PID"]["iterations"]) == 2


def test_7_a_plant_that_floods_its_log_is_capped_and_the_run_goes_on(env, broken):
    """A 500-character log line a step, 6000 steps: about 3 MB, of which 1 MiB is printed, then one line saying the
    rest is dropped (a plant logged 18 MB in 3 short iterations)."""
    from reflearn.fmi.component import LOG_CAP
    rc, out, err = env.cli("run", env.scenario(BASE + f'[plant]\nfmu = "{broken["LogFloodStage"]}"\n'), "--quiet",
                           "--out", "r")
    assert rc == 0 and "report:" in out, err[-500:]
    assert LOG_CAP * 0.9 < len(err.encode()) < LOG_CAP * 1.1
    assert err.count("their further log messages are dropped") == 1 and "Traceback" not in err


# ---- 9: a lock on the run folder ----
def test_9_a_second_run_into_a_locked_folder_is_refused(env, done):
    before = folder_digest(done)
    with RunFolder(done).lock():
        rc, _, err = env.cli("run", env.scenario(BASE.replace("iterations = 2", "iterations = 1")), "--out", done)
    assert rc == 1
    one_line(err, "done", "another `reflearn run` is writing this folder")
    assert folder_digest(done) == before


# ---- 1, 4: untrusted FMUs in a limited child; a dead master takes it along ----
GEN = BASE + '[[method]]\nname = "gen"\ngenerator = "fmu"\ngenerator_fmu = "{fmu}"\n' \
             '[plant]\nstep_timeout = 2.0\n'


@pytest.mark.parametrize("name,words", [("SegfaultGenerator", "killed by SIGSEGV"),
                                        ("ExitGenerator", "ended with exit status 3"),
                                        ("HangGenerator", "no progress")])
def test_1_a_failing_generator_fmu_fails_its_method_only(env, broken, name, words):
    rc, _, err = env.cli("run", env.scenario(GEN.format(fmu=broken[name])), "--out", "r", "--quiet", timeout=120)
    assert rc == 1
    one_line(err, "gen", "generator failed", words, name)
    m = json.loads((env.root / "r" / "metrics.json").read_text())["methods"]
    assert m["PID"]["status"] == "done" and len(m["PID"]["iterations"]) == 2     # the other method's results
    assert m["gen"]["status"] == "failed"
    assert (env.root / "r" / "report.md").exists() and env.leftovers() == []


LEARNER = BASE.replace("iterations = 2", "iterations = 3") + \
    '[[method]]\nname = "lrn"\nlearner = "fmu"\nlearner_fmu = "{fmu}"\nlearner_options = {{ fault = {fault} }}\n' \
    '[plant]\nstep_timeout = 2.0\n'


@pytest.mark.parametrize("fault,words", [(1, "the learner's update failed"), (2, "killed by SIGSEGV"),
                                         (3, "no progress"), (4, "ended with exit status 3")])
def test_1_a_failing_learner_fmu_fails_its_method_only_and_keeps_its_best(env, broken, fault, words):
    """A learner FMU is someone else's code as a plant is: an error it returns, a crash, a hang or exit(3) in its
    update after iteration 1 fails that method (one line, exit 1, not the learner's own exit status), its
    iteration 1 and the report kept, the other method's results whole, nothing left in the temporary folder."""
    text = LEARNER.format(fmu=broken["FaultyLearner"], fault=fault)
    rc, _, err = env.cli("run", env.scenario(text), "--out", "r", "--quiet", timeout=120)
    assert rc == 1
    one_line(err, "lrn", "learner failed after iteration 1", words, "FaultyLearner")
    m = json.loads((env.root / "r" / "metrics.json").read_text())["methods"]
    assert m["PID"]["status"] == "done" and len(m["PID"]["iterations"]) == 3
    assert m["lrn"]["status"] == "failed" and len(m["lrn"]["iterations"]) == 1
    assert (env.root / "r" / "lrn" / "final_reference.csv").exists()
    assert "lrn" in (env.root / "r" / "report.md").read_text() and env.leftovers() == []


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_4_a_killed_master_takes_its_hung_plant_along_and_its_extraction_goes(env, broken):
    text = BASE + f'[plant]\nfmu = "{broken["HangStage"]}"\nstep_timeout = 600.0\n'
    master = env.start("run", env.scenario(text), "--quiet", "--out", "r")
    deadline, kids = time.time() + 120, []
    while time.time() < deadline and not kids:
        kids = [k for k in _children(master.pid) if "spawn_main" in Path(f"/proc/{k}/cmdline").read_text()]
        time.sleep(0.2)
    assert kids, master.communicate()
    time.sleep(3)          # the child is inside the hanging doStep
    os.kill(master.pid, signal.SIGKILL)
    master.wait()
    deadline = time.time() + 10
    while time.time() < deadline and any(_running(k) for k in kids):
        time.sleep(0.1)
    assert not any(_running(k) for k in kids)
    assert any(n.startswith(PREFIX) for n in env.leftovers())      # the killed master's, for now
    rc, _, err = env.cli("run", env.scenario(BASE + f'[plant]\nfmu = "{broken["SegfaultStage"]}"\n'
                                                    'parameters = { fault = 0 }\n', "ok.toml"), "--out", "ok", "--quiet")
    assert rc == 0, err
    assert env.leftovers() == []          # swept by the next run, and the next run's own removed


def test_4_a_killed_master_with_an_in_process_plant_leaves_nothing_once_another_runs(env):
    """The bundled plant runs in the master's own process, extracted to reflearn_fmu_<pid>_*: a SIGKILL leaves that
    folder, which the next run of any master sweeps (every temporary folder is named after its process)."""
    text = BASE.replace("iterations = 2", "iterations = 10000").replace("duration = 0.3", "duration = 2.0")
    master = env.start("run", env.scenario(text), "--quiet", "--out", "r")
    deadline = time.time() + 120
    while time.time() < deadline and not (env.root / "r" / "PID" / "iter_002.csv").exists():
        time.sleep(0.1)
    os.kill(master.pid, signal.SIGKILL)
    master.wait()
    assert any(n.startswith(f"reflearn_fmu_{master.pid}_") for n in env.leftovers()), env.leftovers()
    rc, _, err = env.cli("run", env.scenario(BASE, "ok.toml"), "--out", "ok", "--quiet")
    assert rc == 0, err
    assert env.leftovers() == []


# ---- 3: no traceback on any input ----
@pytest.mark.parametrize("where,value,words", [(("methods", "PID", "final_iteration"), "x",
                                                  "final_iteration 'x' is not an iteration number"),
                                                 (("step",), ":", "step ':' is not a sample time"),
                                                 (("samples",), -3, "samples -3 is not a sample count")])
def test_3_a_tampered_metrics_json_is_refused_by_export_in_one_line(env, where, value, words):
    """(The step case was found by the long fuzz run: float(':') raised.)"""
    rc, _, err = env.cli("run", env.scenario(BASE), "--out", "r", "--quiet")
    assert rc == 0, err
    path = env.root / "r" / "metrics.json"
    m = json.loads(path.read_text())
    node = m
    for k in where[:-1]:
        node = node[k]
    node[where[-1]] = value
    path.write_text(json.dumps(m))
    rc, _, err = env.cli("export", "r", "--reference", "csv", "--out", "x.csv")
    assert rc == 1
    one_line(err, "metrics.json", words)


def test_3_validate_under_a_ulimit_below_the_childs_memory_limit_still_runs_its_child(env, fmus):
    """A child's address-space limit is at most the hard limit it inherits (under `ulimit -v` below
    plant.memory_limit's 4 GiB, setrlimit failed in every child: 'did not start within 120 s')."""
    import resource

    def low():
        resource.setrlimit(resource.RLIMIT_AS, (3 * 1024 ** 3, 3 * 1024 ** 3))
    rc, out, err = env.cli("validate", str(fmus[2]), preexec=low)
    assert rc == 0 and "Traceback" not in err, err
    assert "learner = " in out


# ---- 7: resource limits ----
def test_7_a_huge_model_description_recording_or_method_list_is_refused_before_it_is_read(fmus, in_tmp, capsys):
    """A modelDescription.xml over 32 MiB (an FMU of 10^6 variables took validate 67 s and 3.7 GB) is refused by
    the archive check, before any XML is parsed; a recording over 200 MiB (a 618 MB one took 5.1 GB) before it is
    read; a scenario of more than 1000 methods (60,000 were accepted)."""
    from reflearn.cli import main
    big = in_tmp / "big.fmu"
    with zipfile.ZipFile(fmus[2]) as src, zipfile.ZipFile(big, "w", zipfile.ZIP_DEFLATED) as out:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b"<ModelVariables>", b"<ModelVariables><!--" + b" " * (33 * 1024 ** 2) + b"-->")
            out.writestr(item, data)
    assert main(["validate", str(big)]) == 1
    out = capsys.readouterr().out
    assert "[FAIL] archive" in out and "modelDescription.xml is 34614" in out and "more than the 33554432" in out
    from reflearn.trial import recording
    rec = in_tmp / "huge.csv"
    with open(rec, "wb") as f:          # sparse: the size is checked before anything is read
        f.truncate(recording.MAX_RECORDING_BYTES + 1)
    with pytest.raises(recording.RecordingError, match=r"huge.csv: \d+ bytes, more than the 209715200"):
        recording.read(rec, None)
    (in_tmp / "many.toml").write_text('[run]\nname = "many"\n' + "".join(f'[[method]]\nname = "m{i}"\n'
                                                                        for i in range(1001)))
    assert main(["run", "many.toml", "--out", "many"]) == 1
    assert "1001 [[method]] tables, more than the 1000" in capsys.readouterr().err


@pytest.mark.parametrize("trajectory, key", [
    ('kind = "raster"\nscan = { line_rate = 10.0, lines = 1000000000, x_range = [0.0, 60.0], y_range = [0.0, 60.0] }',
     "trajectory.scan: the scan is 1e+12 samples"),
    ('kind = "sine"\nwave = { frequency = 10.0, amplitude = 10.0, periods = 1000000 }',
     "trajectory.wave.periods: the sine is 1e+09 samples")])
def test_7_a_trajectory_over_the_sample_cap_is_refused_before_it_is_made(fmus, in_tmp, capsys, trajectory, key):
    """Checked before the arrays are allocated (the raster asked numpy for 7.3 TiB and failed on it), and a sweep's
    cases before they are drawn."""
    from reflearn.cli import main
    plant = "bundled:XYStage" if "raster" in trajectory else "bundled:PiezoStage"
    (in_tmp / "big.toml").write_text(f'[run]\nname = "big"\n[plant]\nfmu = "{plant}"\n[trajectory]\n{trajectory}\n'
                                     '[[method]]\nname = "PID"\n')
    assert main(["run", "big.toml", "--out", "big"]) == 1
    err = capsys.readouterr().err
    assert key in err and "out of memory" not in err
    assert main(["sweep", "big.toml", "--random", "plant.parameters.Kp=uniform(0,1)", "--samples", "100000000",
                 "--out", "sw"]) == 1
    assert "100000000 cases (samples x grid points), more than the 100000 a sweep runs" in capsys.readouterr().err
    assert not (in_tmp / "sw").exists()

def test_7_a_plant_that_allocates_without_bound_hits_its_memory_limit(env, broken):
    text = BASE + f'[plant]\nfmu = "{broken["HogStage"]}"\nmemory_limit = 512\n'
    rc, _, err = env.cli("run", env.scenario(text), "--out", "r", "--quiet", timeout=120)
    assert rc == 1
    one_line(err, "PID", "plant failed in iteration 1", "memory limit 512 MiB")
    assert env.leftovers() == []


def test_7_a_device_as_plant_fmu_is_refused_at_once(env):
    rc, _, err = env.cli("run", env.scenario(BASE + '[plant]\nfmu = "/dev/zero"\n'), timeout=60)
    assert rc == 1
    one_line(err, "/dev/zero", "not a regular file")


# ---- the fuzz test: random bytes, TOML and CSV at `reflearn run` and `reflearn validate` ----
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

from reflearn.scenario import SCHEMA  # noqa: E402

# seeded; REFLEARN_FUZZ_EXAMPLES=N runs N cases per strategy (the long run of the note)
FUZZ = settings(max_examples=int(os.environ.get("REFLEARN_FUZZ_EXAMPLES", "8")), deadline=None,
                suppress_health_check=list(HealthCheck), derandomize=True)
SHORT = ["--set", "run.iterations=1", "--set", "trajectory.duration=0.3", "--set", "dnn.epochs=1"]
ATOMS = st.one_of(st.integers(-2 ** 70, 2 ** 70), st.floats(), st.booleans(), st.text(max_size=12),
                  st.sampled_from(["identity", "fmu", "rbfnn", "ilc_reference", "csv", "nurbs", "bundled:PiezoStage",
                                   "bundled:../x", "/dev/zero", "x.csv", "..", "npz", "on", "off"]))
VALUES = st.one_of(ATOMS, st.lists(ATOMS, max_size=3), st.dictionaries(st.sampled_from(["x", "x_r", "gain", "name"]),
                                                                        ATOMS, max_size=2))


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v > 0 else "-inf") if abs(v) == float("inf") else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(map(_toml, v)) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"
    return str(v)


@st.composite
def scenarios(draw) -> str:
    """A TOML scenario: random keys of the schema (and a few others) with random values."""
    lines = ["[run]", f"name = {_toml(draw(st.sampled_from(['f', 'a b', '../x', '', 'ok'])))}"]
    for section, schema in SCHEMA.items():
        fields = schema[0] if isinstance(schema, list) else schema
        keys = draw(st.lists(st.sampled_from(sorted(fields) + ["bogus"]), max_size=3, unique=True))
        if section == "method":
            lines.append("[[method]]")
        elif section != "run":
            lines.append(f"[{section}]")
        lines += [f"{k} = {_toml(draw(VALUES))}" for k in keys if k not in ("name", "generator", "model")]
        if section == "method":
            lines.append(f"name = {_toml(draw(st.sampled_from(['PID', 'A B', 'checkpoint'])))}")
    return "\n".join(lines) + "\n"


CSV_ROWS = st.lists(st.tuples(st.one_of(st.floats(), st.integers(-5, 5)), st.floats()), max_size=40)


@st.composite
def csvs(draw) -> bytes:
    if draw(st.booleans()):
        return draw(st.binary(max_size=200))
    rows = draw(CSV_ROWS)
    head = draw(st.sampled_from(["time,x_d", "x_d,time", "time", "t,x"]))
    return (head + "\n" + "".join(f"{a},{b}\n" for a, b in rows)).encode()


def _attack(args, files: dict, keep=frozenset()) -> None:
    """Run the command in a fresh folder and check what the issue asks of every input (`keep`: folders of the
    files beside the command's)."""
    import tempfile
    import uuid
    root = Path(tempfile.mkdtemp(prefix="fuzz_"))
    try:
        e, mark = Env(root), uuid.uuid4().hex
        for name, data in files.items():
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            (root / name).write_bytes(data)
        p = subprocess.Popen([sys.executable, "-m", "reflearn.cli", *args], cwd=root,
                             env={**e.env(), "REFLEARN_FUZZ_MARK": mark}, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, errors="replace")
        try:
            _, err = p.communicate(timeout=180)
        except subprocess.TimeoutExpired:
            p.kill()
            raise
        assert p.returncode in (0, 1, 2), (p.returncode, err)
        assert "Traceback" not in err, err
        assert set(os.listdir(root)) <= set(files) | {"out", "tmp"} | set(keep), os.listdir(root)
        inside = {str(p.relative_to(root)) for k in keep for p in (root / k).rglob("*") if p.is_file()}
        assert inside <= set(files), inside - set(files)
        assert e.leftovers() == []
        assert not _marked(mark), "a process of the run outlived it"
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _marked(mark: str) -> list[int]:
    found = []
    for d in Path("/proc").glob("[0-9]*"):
        try:
            if f"REFLEARN_FUZZ_MARK={mark}".encode() in (d / "environ").read_bytes() and _running(int(d.name)):
                found.append(int(d.name))
        except OSError:
            pass
    return found


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), scenarios().map(str.encode)))
def test_fuzz_run_with_random_scenarios(fmus, data):
    _attack(["run", "s.toml", "--out", "out", "--quiet", *SHORT], {"s.toml": data})


@FUZZ
@given(table=csvs())
def test_fuzz_run_with_random_trajectory_tables(fmus, table):
    text = BASE.replace("duration = 0.3", 'kind = "csv"\nfile = "x.csv"').replace("iterations = 2", "iterations = 1")
    _attack(["run", "s.toml", "--out", "out", "--quiet"], {"s.toml": text.encode(), "x.csv": table})


@st.composite
def archives(draw) -> bytes:
    """Random bytes, or a zip of random entries (a random or a truncated model description among them)."""
    import io
    if draw(st.booleans()):
        return draw(st.binary(max_size=300))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("modelDescription.xml", draw(st.sampled_from(
            [b"", b"<fmiModelDescription", b'<?xml version="1.0"?><fmiModelDescription fmiVersion="2.0"/>'])) +
            draw(st.binary(max_size=50)))
        for name in draw(st.lists(st.sampled_from(["binaries/linux64/x.so", "resources/a", "documentation/i"]),
                                  max_size=2, unique=True)):
            z.writestr(name, draw(st.binary(max_size=50)))
    return buf.getvalue()


@FUZZ
@given(fmu=archives(), timeout=st.sampled_from(["20", "nan", "0", "-1", "x"]))
def test_fuzz_validate_with_random_archives(fmus, fmu, timeout):
    _attack(["validate", "x.fmu", "--timeout", timeout, "--map", "x_r=x_r"], {"x.fmu": fmu})


@st.composite
def tampered_metrics(draw, text: str) -> bytes:
    """A finished run's metrics.json with random values at random places (or cut, or random bytes)."""
    how = draw(st.sampled_from(["value", "value", "value", "cut", "bytes"]))
    if how == "bytes":
        return draw(st.binary(max_size=200))
    if how == "cut":
        return text.encode()[:draw(st.integers(0, len(text)))]
    doc = json.loads(text)
    for _ in range(draw(st.integers(1, 3))):
        node, keys = doc, []
        while isinstance(node, (dict, list)) and node and draw(st.booleans()):
            key = draw(st.sampled_from(sorted(node) if isinstance(node, dict) else range(len(node))))
            keys.append(key)
            node = node[key]
        parent = doc
        for key in keys[:-1]:
            parent = parent[key]
        if keys:
            parent[keys[-1]] = draw(VALUES)
    return json.dumps(doc).encode()


@FUZZ
@given(data=st.data())
def test_fuzz_export_with_tampered_metrics(finished, data):
    """export reads metrics.json (a user's file once written): tampered, it gives exit 0, 1 or 2, no traceback."""
    text = (finished / "metrics.json").read_text()
    files = {f"done/{p.relative_to(finished)}": p.read_bytes() for p in finished.rglob("*") if p.is_file()}
    files["done/metrics.json"] = data.draw(tampered_metrics(text))
    kind = data.draw(st.sampled_from([["--reference", "csv", "--out", "out/x.csv"], ["--system", "ssp", "--out",
                                      "out/x.ssp"], ["--learner", "fmu", "--out", "out/l.fmu"]]))
    _attack(["export", "done", *kind], files, keep={"done"})

