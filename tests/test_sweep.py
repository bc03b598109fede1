"""reflearn sweep: cases on a LocalCluster and on a separate scheduler / worker, and a dead worker."""
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")

from reflearn import cli, scenario  # noqa: E402
from reflearn.tools import sweep  # noqa: E402
from reflearn.master import run_scenario  # noqa: E402
from reflearn.scenario import ScenarioError  # noqa: E402

SCEN = Path(__file__).resolve().parents[1] / "scenarios"
ONLINE = str(SCEN / "online.toml")
SHORT = ["trajectory.duration=0.3", "run.iterations=2"]
# 2 x 2 grid x 1 random sample = 4 cases; K = -0.04 makes the RBFNN methods raise (PID runs first)
ARGS = [ONLINE, "--set", SHORT[0], "--set", SHORT[1], "--grid", "plant.parameters.k=0.9,1.1",
        "--grid", "method.learner_options.K=0.04,-0.04", "--random", "plant.parameters.noise_seed=randint(1,1000)",
        "--samples", "1", "--seed", "7"]
METRIC_COLS = ("status", "final_iteration", "iterations", "e_max", "e_rms", "e_raver")


def read_table(path) -> list[dict]:
    """sweep.csv back as rows of strings."""
    import csv
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def local_sweep(fmus, tmp_path_factory):
    """The sweep of ARGS on a LocalCluster with two workers: (exit status, rows of sweep.csv, out)."""
    out = tmp_path_factory.mktemp("local") / "sweep"
    rc = cli.main(["sweep", *ARGS, "--workers", "2", "--out", str(out)])
    return rc, read_table(out / "sweep.csv"), out


def test_expand_grid_random_and_ids():
    cases = sweep.expand(["a.k=1,2.5", "method.learner=rbfnn,none"], ["b=uniform(0,1)", "c=choice(1,x)"],
                         samples=3, seed=5, base=["run.iterations=2"])
    assert len(cases) == 2 * 2 * 3
    assert cases[0]["overrides"][0] == "run.iterations=2"
    assert cases[0]["overrides"][2] == 'method.learner="rbfnn"'
    assert {c["varied"]["a.k"] for c in cases} == {1, 2.5}
    assert all(0 <= c["varied"]["b"] < 1 and c["varied"]["c"] in (1, "x") for c in cases)
    again = sweep.expand(["a.k=1,2.5", "method.learner=rbfnn,none"], ["b=uniform(0,1)", "c=choice(1,x)"],
                         samples=3, seed=5, base=["run.iterations=2"])
    assert [c["id"] for c in again] == [c["id"] for c in cases]      # stable ids, same draws
    assert len({c["id"] for c in cases}) == len(cases)
    other = sweep.expand(["a.k=1,2.5"], ["b=uniform(0,1)"], samples=3, seed=6)
    assert other[0]["varied"]["b"] != cases[0]["varied"]["b"]
    # every override round-trips through set_override
    data = {}
    for o in cases[1]["overrides"]:
        scenario.set_override(data, o)
    assert data["b"] == cases[1]["varied"]["b"] and data["a"]["k"] == cases[1]["varied"]["a.k"]


@pytest.mark.parametrize("bad", ["k=gauss(0,1)", "k=uniform(1)", "k=uniform(a,b)", "k=__import__('os')",
                                 "k=randint(1.5,3)", "=uniform(0,1)", "k=uniform(nan,1)", "k=uniform(1,inf)",
                                 "k=uniform(-1e308,1e308)"])
def test_random_spec_is_data_not_code(bad):
    with pytest.raises(ScenarioError):
        sweep.parse_random(bad)


def test_a_sweep_whose_every_case_fails_says_so_and_exits_1(fmus, in_tmp, capsys):
    """Each case's only method fails before it runs (an ILC lead longer than the task): the cases count as
    failed, not finished (the summary said "2 finished, 0 failed" with an empty table, exit 0)."""
    path = in_tmp / "ilc.toml"
    path.write_text('[run]\nname = "s"\niterations = 2\n[trajectory]\nduration = 0.3\n'
                    '[[method]]\nname = "M"\nlearner = "ilc_reference"\n')
    rc = cli.main(["sweep", str(path), "--grid", "method.learner_options.lead=100000,200000", "--workers", "1",
                   "--out", str(in_tmp / "sw")])
    out = capsys.readouterr().out
    assert rc == 1 and "2 cases, 0 finished, 2 failed" in out and "every method failed: M: learner failed" in out


def test_local_cluster_table_matches_cases_run_alone(local_sweep, in_tmp):
    rc, rows, out = local_sweep
    assert rc == 1                                                    # two cases failed
    cases = {r["case"] for r in rows}
    assert len(cases) == 4
    failed = {r["case"] for r in rows if r["error"]}
    assert len(failed) == 2
    assert all(r["plant.parameters.k"] in ("0.9", "1.1") for r in rows)
    for r in rows:
        if r["case"] in failed:
            assert r["method.learner_options.K"] == "-0.04"
            assert "K must be positive" in r["error"] and r["method"] == "PID" and r["status"] == "done"
        else:
            assert r["status"] == "done" and float(r["e_rms"]) > 0
    good = sorted(cases - failed)
    assert len(good) == 2 and len([r for r in rows if r["case"] in good]) == 6     # 3 methods each
    spec = json.loads((out / "sweep.json").read_text())
    for cid in good:                                                  # run each good case alone
        overrides = next(c["overrides"] for c in spec["cases"] if c["id"] == cid)
        root = run_scenario(scenario.load(ONLINE, overrides + [f'run.out="{in_tmp / cid}"']), quiet=True)
        alone = json.loads((root / "metrics.json").read_text())["methods"]
        for r in (r for r in rows if r["case"] == cid):
            m = alone[r["method"]]
            j = m["final_iteration"]
            assert (r["status"], int(r["final_iteration"]), int(r["iterations"])) == (m["status"], j, len(m["iterations"]))
            for k in ("e_max", "e_rms", "e_raver"):
                assert float(r[k]) == m["iterations"][j - 1][k], (cid, r["method"], k)
    import pyarrow.parquet as pq
    table = pq.read_table(out / "sweep.parquet").to_pylist()
    assert [t["e_rms"] for t in table] == [float(r["e_rms"]) if r["e_rms"] else None for r in rows]
    for png in ("spread", "convergence"):
        assert (out / "plots" / f"{png}.png").stat().st_size > 10_000
    assert "Failed cases" in (out / "report.md").read_text()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    """A dask scheduler and workers as separate processes on loopback."""

    ENV = {"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0",
           "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0"}

    def __init__(self, cwd: Path):
        self.cwd, self.procs = cwd, []
        self.address = f"tcp://127.0.0.1:{_free_port()}"
        self._start("distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
                    self.address.rsplit(":", 1)[1], "--no-dashboard")

    def _start(self, module, *args):
        log = open(self.cwd / f"{module.rsplit('_', 1)[1]}-{len(self.procs)}.log", "w")
        p = subprocess.Popen([sys.executable, "-m", module, *args], cwd=self.cwd, stdout=log, stderr=log,
                             env={**os.environ, **self.ENV})
        self.procs.append(p)
        return p

    def worker(self, n_expected: int) -> subprocess.Popen:
        """Start a worker (one thread, no nanny: killing the process kills the worker); wait for it."""
        p = self._start("distributed.cli.dask_worker", self.address, "--nthreads", "1", "--no-nanny",
                        "--host", "127.0.0.1", "--no-dashboard")
        from distributed import Client
        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(n_expected, timeout=60)
        return p

    def close(self):
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()


@pytest.fixture
def cluster(in_tmp):
    c = Cluster(in_tmp)
    yield c
    c.close()


def test_scheduler_and_worker_processes_give_the_same_table(local_sweep, cluster, in_tmp):
    cluster.worker(1)
    rc = cli.main(["sweep", *ARGS, "--scheduler", cluster.address, "--out", str(in_tmp / "remote")])
    assert rc == 1
    assert read_table(in_tmp / "remote" / "sweep.csv") == local_sweep[1]


def _state(case_dir: Path) -> str:
    try:
        methods = json.loads((case_dir / "metrics.json").read_text())["methods"]
    except (OSError, ValueError):
        return "none"
    done = methods and all(m["status"] != "running" for m in methods.values()) and (case_dir / "report.md").exists()
    return "finished" if done and len(methods) == 3 else "running"


def test_killed_worker_loses_only_its_case_and_rerun_completes_it(fmus, cluster, in_tmp):
    out = in_tmp / "sweep"
    args = dict(grid=["plant.parameters.k=0.85,0.95,1.05,1.15"], base=["trajectory.duration=1.0", "run.iterations=6"],
                scheduler=cluster.address, out=out, log=lambda m: None)
    first = cluster.worker(1)
    ids = [c["id"] for c in sweep.expand(args["grid"], base=args["base"])]
    dirs = [out / "cases" / i for i in ids]
    box = {}
    t = threading.Thread(target=lambda: box.update(res=sweep.run_sweep(ONLINE, **args)))
    t.start()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:            # one case finished, another one under way on the worker
        states = [_state(d) for d in dirs]
        if states.count("finished") >= 1 and "running" in states:
            break
        time.sleep(0.02)
    else:
        pytest.fail(f"no case got under way: {states}")
    first.kill()
    first.wait()
    victim = ids[states.index("running")]
    cluster.worker(1)                             # a fresh worker takes the cases not started yet
    t.join(180)
    res = box["res"]
    assert res["failed"] == [victim]
    assert "KilledWorker" in next(r["error"] for r in res["rows"] if r["case"] == victim)
    assert all(_state(out / "cases" / i) == "finished" for i in ids if i != victim)
    stamps = {i: (out / "cases" / i / "metrics.json").stat().st_mtime_ns for i in ids if i != victim}
    again = sweep.run_sweep(ONLINE, **args)       # the re-run completes it and recomputes nothing else
    assert again["ran"] == [victim] and sorted(again["skipped"]) == sorted(stamps) and not again["failed"]
    assert all((out / "cases" / i / "metrics.json").stat().st_mtime_ns == s for i, s in stamps.items())
    rows = read_table(out / "sweep.csv")
    assert len(rows) == 4 * 3 and all(r["status"] == "done" and not r["error"] for r in rows)
    # the re-run case is the same as a case run alone (deterministic)
    alone = run_scenario(scenario.load(ONLINE, next(c["overrides"] for c in again["cases"] if c["id"] == victim)
                                       + [f'run.out="{in_tmp / "alone"}"']), quiet=True)
    m = json.loads((alone / "metrics.json").read_text())["methods"]["Online-RBFNN"]
    assert float(next(r["e_rms"] for r in rows if r["case"] == victim and r["method"] == "Online-RBFNN")) \
        == m["iterations"][m["final_iteration"] - 1]["e_rms"]
