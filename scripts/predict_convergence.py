"""Predicted convergence of a scenario's learners on other identified stages.

    python scripts/predict_convergence.py SCENARIO MODEL [MODEL ...]

For every method of SCENARIO whose learner has a prediction (reflearn.registry: LearnerEntry.predict), prints
max |Q(1 - L G)| (|1 - Q L G| for the P-type ILC, whose Q acts on the update) and where, with G each MODEL
(a model file of `reflearn identify`, e.g. one identified on the stage with another stiffness): a model-based
learner (ilc_filtered, ilc_norm_optimal, ilc_constrained) is made by wiring.make_learner with the scenario's
own model, so the line says whether that design still converges there; the others (rbfnn, ilc_reference,
ilc_uff) are predicted on MODEL with the method's options. A MODEL of another channel than the learner's
(x_r -> x, u_ff -> x) is skipped.
"""
import sys

from reflearn import registry, scenario
from reflearn.ident.model import load_model
from reflearn.wiring import make_learner


def main(argv):
    resolved = scenario.load(argv[0])
    models = {path: load_model(path) for path in argv[1:]}
    for method in resolved.methods:
        entry = registry.LEARNERS.get(method.learner)
        if entry is None or entry.predict is None:
            continue
        for path, g in models.items():
            try:
                if entry.needs_model:
                    c = make_learner(method, g.sample_time, argv[0]).convergence(g)
                else:
                    c = entry.prediction({g.input: g}, method.learner_options)
            except ValueError:          # the model is of another channel than the learner's
                continue
            print(f"{method.name} on {path} (bandwidth {g.bandwidth():.1f} Hz): max {c['max_factor']:.3f} at "
                  f"{c['at_hz']:.0f} Hz, predicted to {c['predicted'][:-1]}")


if __name__ == "__main__":
    main(sys.argv[1:])
