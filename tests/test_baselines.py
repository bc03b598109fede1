

def _run(resolved_methods, tmp, iterations, duration=0.5):
    from reflearn.master import run_scenario
    from reflearn.results import RunFolder
    raw = {"run": {"name": "b", "iterations": iterations, "out": str(tmp / "run")},
           "trajectory": {"duration": duration}, "method": resolved_methods}
    root = run_scenario(scenario.parse(raw), quiet=True)
    return RunFolder(root).read_metrics()["methods"]


def _errors(entry):
    return [m["e_rms"] for m in entry["iterations"]]


def test_norm_optimal_converges_fast_and_monotonically(nominal, tmp_path):
    out, _ = nominal
    methods = _run([{"name": "PID", "iterations": 1},
                    {"name": "NO", "learner": "ilc_norm_optimal", "learner_options": {"model": str(out / "x_r")}}],
                   tmp_path, 5)
    pid, e = _errors(methods["PID"])[0], _errors(methods["NO"])
    assert e[2] <= 0.10 * pid
    assert all(b <= a * 1.1 + 0.5e-3 for a, b in zip(e, e[1:]))    # non-increasing within the 2 nm noise
    assert e[-1] < 2 * 2e-3                                          # within 2x the noise floor
    assert methods["NO"]["convergence"]["predicted"] == "converges"


def test_filtered_ilc_through_u_ff_converges_where_p_type_does_not(nominal, tmp_path):
    out, _ = nominal
    methods = _run([{"name": "P", "learner": "ilc_uff", "learner_options": {"gain": 0.8, "lead": 2, "patience": 10}},
                    {"name": "F", "learner": "ilc_filtered", "learner_options": {
                        "model": str(out / "u_ff"), "target": "u_ff", "gain": 1.0, "beta": 1e-4}}], tmp_path, 5)
    p, f = _errors(methods["P"]), _errors(methods["F"])
    assert all(b < a for a, b in zip(f, f[1:])) and f[-1] < 0.5 * f[0]
    assert min(p) > 0.9 * p[0]                     # P-type through u_ff does not get below 90 % of the PID


@pytest.mark.parametrize("options", [{"l": "lead", "gain": 0.8, "lead": 2, "q_cutoff": 500.0},
                                     {"l": "inverse", "gain": 1.0},
                                     {"l": "lead", "gain": 2.5, "lead": 2, "q_cutoff": 500.0},
                                     {"l": "inverse", "gain": 2.5}])
def test_predicted_convergence_agrees_with_the_runs(nominal, tmp_path, options):
    """|Q(1 - L G)| < 1 from the identified model predicts whether the error shrinks on the plant."""
    out, _ = nominal
    methods = _run([{"name": "F", "learner": "ilc_filtered",
                     "learner_options": {"model": str(out / "x_r"), "patience": 10, **options}}], tmp_path, 4)
    predicted = methods["F"]["convergence"]["predicted"]
    e = _errors(methods["F"])
    assert predicted == ("converges" if options["gain"] < 2 else "diverges")
    assert (e[-1] < 0.5 * e[0]) == (predicted == "converges")


def test_lifted_solver_handles_100k_samples_without_a_dense_matrix(nominal):
    from reflearn.ident.lifted import LiftedModel
    out, _ = nominal
    n = 100_000
    lifted = LiftedModel(load_model(out / "x_r"), n)
    target = np.sin(np.linspace(0, 40 * np.pi, n)) * np.hanning(n)
    u = lifted.inverse(target, 0.01)
    err = lifted.apply(u) - target
    assert np.sqrt(np.mean(err ** 2)) < 0.05 * np.sqrt(np.mean(target ** 2))
    v = np.random.default_rng(0).standard_normal(n)
    w = np.random.default_rng(1).standard_normal(n)
    assert np.dot(lifted.apply(v), w) == pytest.approx(np.dot(v, lifted.adjoint(w)), rel=1e-9)


def test_linear_inverse_generator_beats_the_pid(nominal, tmp_path):
    out, _ = nominal
    methods = _run([{"name": "PID"}, {"name": "LI", "generator": "linear_inverse", "model": str(out / "x_r")}],
                   tmp_path, 1)
    assert _errors(methods["LI"])[0] < 0.3 * _errors(methods["PID"])[0]
