"""Predicted convergence of a scenario's linear learners on other identified stages.

    python scripts/predict_convergence.py SCENARIO MODEL [MODEL ...]

For every method of SCENARIO with a model-based learner (ilc_filtered, ilc_norm_optimal,
ilc_constrained; built by wiring.make_learner with the scenario's own model) and every P-type
ilc_reference, prints max |Q(1 - L G)| (|1 - Q L G| for P-type, whose Q acts on the update) and
where, with G each MODEL (an x_r model file of `reflearn identify`, e.g. one identified on the
stage with another stiffness): whether the design, made on its own model, still converges there.
"""
import sys

from reflearn import scenario
from reflearn.ident.model import load_model
from reflearn.learn import convergence as cv
from reflearn.master import MODEL_LEARNERS
from reflearn.wiring import make_learner


def main(argv):
    resolved = scenario.load(argv[0])
    models = {path: load_model(path) for path in argv[1:]}
    for method in resolved.methods:
        for path, g in models.items():
            target = method.learner_options.get("target", "x_r")
            if method.learner in MODEL_LEARNERS and target == g.input:
                c = make_learner(method, g.sample_time, argv[0]).convergence(g)
            elif method.learner == "ilc_reference":
                c = cv.p_type_factor(method.learner_options, g, g.sample_time)
            else:
                continue
            print(f"{method.name} on {path} (bandwidth {g.bandwidth():.1f} Hz): max {c['max_factor']:.3f} at "
                  f"{c['at_hz']:.0f} Hz, predicted to {c['predicted'][:-1]}")


if __name__ == "__main__":
    main(sys.argv[1:])
