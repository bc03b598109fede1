"""`reflearn bench` runs and reports every figure (no timing is asserted here)."""
import json
import subprocess
import sys


SMALL_JOBS = ["--set", "dnn.train_seeds=[1, 2]", "--set", "dnn.train_duration=0.5", "--set", "dnn.epochs=2",
              "--set", "trajectory.duration=0.3"]


def test_bench_json_has_every_figure(fmus, in_tmp):
    proc = subprocess.run([sys.executable, "-m", "reflearn.cli", "bench", "--steps", "3000", "--repeat", "2",
                           "--long-durations", "0.3,0.6", "--long-periods", "4,8", "--learner-samples", "2000", "--json", *SMALL_JOBS],
                          capture_output=True, text=True, cwd=in_tmp)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout)
    assert r["machine"]["cores"] >= 1 and r["peak_memory_mib"] > 0
    for name in ("PiezoStage", "Passthrough"):
        fr = r["fmus"][name]
        assert fr["fast_and_per_step_paths_agree"] is True
        for loop in ("a_c_driver", "b_master_plant", "b_master_per_step_python", "b_master_plant_isolated",
                     "d_fmpy_simulate_fmu", "e_libcosim"):
            s = fr["loops"][loop]
            assert s["min_us"] <= s["median_us"] <= s["max_us"] and s["ratio_to_a"] > 0
    lf = r["learner_fmu"]
    assert lf["repetitions"] == 5 and lf["samples"] >= 2000 and set(lf["gaps"]) == {"0", "100"}
    for g in lf["gaps"].values():
        assert 0 < g["median_us"] <= g["p99_us"] <= g["worst_with_boundary_us"]
        assert max(g["worst_inside_us"], g["worst_boundary_us"]) == g["worst_with_boundary_us"]
    jobs = r["jobs"]
    cold, warm = jobs["main_job"]["cold"], jobs["main_job"]["warm"]
    assert cold["hybrid_e_rms"] == warm["hybrid_e_rms"] > 0          # the cached model gives the same run
    assert warm["peak_memory_mib"] < cold["peak_memory_mib"]          # no torch without training
    assert jobs["main_job"]["training"]["epochs"] == 2
    piezo, vendor = jobs["training"]["PiezoStage_10kHz"], jobs["training"]["VendorStage_20kHz"]
    assert piezo["step"] == 1e-4 and vendor["step"] == 5e-5 and vendor["samples"] == 2 * piezo["samples"]
    tasks = jobs["training"]["PiezoStage_10kHz_tasks_family"]
    assert tasks["offline_dnn"]["epochs"] == 2 and tasks["offline_dnn"]["training_seconds"] > 0
    for stage in (piezo, vendor):
        for model in ("offline_dnn", "forward_dnn"):
            m = stage[model]
            assert m["epochs"] == 2 and m["training_seconds"] > 0 and 0 < m["e_rms"] <= m["e_max"]
    long = jobs["long_trajectories"]
    assert [long[d]["samples"] for d in ("0.3", "0.6")] == [3000, 6000]
    for row in long.values():
        assert row["iterations"] == 10 and row["iteration_ratio_to_a"] > 1
        assert set(row["parts_us_per_sample"]) == {"plant", "metrics", "write", "learner", "checkpoint"}
        assert sum(row["parts_us_per_sample"].values()) <= row["iteration_us_per_sample"] * 1.0001
    scan = jobs["continuous_scan"]
    assert [scan[n]["periods"] for n in ("4", "8")] == [4, 8] and all(r["status"] == "done" for r in scan.values())
    for row in scan.values():
        assert 0 < row["seconds_per_period_first"] and 0 < row["e_rms_last_tenth"] < row["e_rms_second_tenth"]
    proc = subprocess.run([sys.executable, "-c", "import json, sys; from reflearn.tools.bench import format_bench; "
                           "print(format_bench(json.load(sys.stdin)))"], input=json.dumps(r), capture_output=True,
                          text=True)
    assert proc.returncode == 0 and "| cold |" in proc.stdout and "VendorStage_20kHz" in proc.stdout \
        and "never reset" in proc.stdout, proc.stderr
