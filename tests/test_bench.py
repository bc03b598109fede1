"""`reflearn bench` runs and reports every figure (no timing is asserted here)."""
import json
import subprocess
import sys


def test_bench_json_has_every_figure(fmus, in_tmp):
    proc = subprocess.run([sys.executable, "-m", "reflearn.cli", "bench", "--steps", "3000", "--repeat", "2",
                           "--hybrid-duration", "0.3", "--learner-samples", "2000", "--json"], capture_output=True, text=True, cwd=in_tmp)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout)
    assert r["machine"]["cores"] >= 1 and r["peak_memory_mib"] > 0
    for name in ("PiezoStage", "Passthrough"):
        fr = r["fmus"][name]
        assert fr["fast_and_per_step_paths_agree"] is True
        for loop in ("a_c_driver", "b_master_plant", "b_master_per_step_python", "b_master_plant_isolated", "c_learning_iteration", "c_learning_iteration_csv_results",
                     "d_fmpy_simulate_fmu", "e_libcosim"):
            s = fr["loops"][loop]
            assert s["min_us"] <= s["median_us"] <= s["max_us"] and s["ratio_to_a"] > 0
    h = r["hybrid_run"]
    assert h["iterations"] == 10 and h["samples"] == 3000
    for key in ("data_collection_seconds", "dnn_training_seconds", "dnn_inference_seconds", "iterations_seconds"):
        assert h[key] >= 0
    lf = r["learner_fmu"]
    assert lf["repetitions"] == 5 and lf["samples"] >= 2000 and set(lf["gaps"]) == {"0", "100"}
    for g in lf["gaps"].values():
        assert 0 < g["median_us"] <= g["p99_us"] <= g["worst_with_boundary_us"]
        assert max(g["worst_inside_us"], g["worst_boundary_us"]) == g["worst_with_boundary_us"]
