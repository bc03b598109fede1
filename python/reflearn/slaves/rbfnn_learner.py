"""pythonfmu script: the online RBFNN learner (Section 4) as an FMU that learns across repetitions.

Time runs on across repetitions of the task: repetition j covers [j T, (j+1) T) with
T = period_samples * sample_time, the paper's Delta(.) = (.)(t) - (.)(t - T). At sample k of a
repetition the host sets x_d(k), x_init(k) (the reference to start from: x_d, or the DNN's
x_r_off for hybrid learning) and x(k) (the stage's measured position at t_k), reads x_r(k)
(computed from the inputs and the weights: direct feedthrough, no step needed), applies it
to the stage, then calls doStep. After the last sample of a repetition the per-point weights
are updated by Eq. (22) (reflearn.learn.rbfnn.RbfnnLearner, the same code as the master's Python
slave), and the next repetition plays the new reference. During the first repetition x_r = x_init.
The host resets the stage for every repetition, not this FMU.

`state_file` (optional): the weights are loaded from this .npz at initialisation when it
exists and saved to it after every update, so learning can continue in a later session.
"""
from pathlib import Path

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String


class ReflearnRbfnnLearner(Fmi2Slave):
    author = "reflearn"
    description = "Online RBFNN reference learner (Li et al. 2022, Eq. 22), one network per trajectory point"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.x_d = 0.0
        self.x_init = 0.0
        self.x = 0.0
        self.period_samples = 1000
        self.sample_time = 1e-4
        self.alpha, self.K, self.gain, self.cutoff = 880.0, 0.04, 0.8, 300.0
        self.state_file = ""
        self.iterations = 0
        self.stopped = 0
        self.reference = None
        self.k = 0
        for name, desc in (("x_d", "desired position [um]"), ("x_init", "reference of the first repetition [um]"),
                           ("x", "measured position at this sample [um]")):
            self.register_variable(Real(name, causality=Fmi2Causality.input, description=desc))
        self.register_variable(Real("x_r", causality=Fmi2Causality.output, initial=Fmi2Initial.exact,
                                    description="reference for this sample [um]", getter=self._x_r))
        for name, desc in (("sample_time", "sample time [s]"), ("alpha", "alpha of eps = e' + alpha e [1/s]"),
                           ("K", "K of Eq. (22)"), ("gain", "pointwise learning gain alpha^2 K Q |S|^2"),
                           ("cutoff", "zero-phase low-pass of e before differencing [Hz]")):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                        description=desc))
        self.register_variable(Integer("period_samples", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed, description="samples in one repetition"))
        self.register_variable(String("state_file", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed, description="weights file (.npz), optional"))
        self.register_variable(Integer("iterations", causality=Fmi2Causality.output, initial=Fmi2Initial.exact,
                                       variability=Fmi2Variability.discrete,
                                       description="updates done"))
        self.register_variable(Integer("stopped", causality=Fmi2Causality.output, initial=Fmi2Initial.exact,
                                       variability=Fmi2Variability.discrete,
                                       description="1 when the divergence guard stopped learning (best kept)"))

    def exit_initialization_mode(self):
        from reflearn.learn.rbfnn import RbfnnLearner
        n = int(self.period_samples)
        self.learner = RbfnnLearner(sample_time=self.sample_time, alpha=self.alpha, K=self.K, gain=self.gain,
                                    cutoff=self.cutoff)
        self.buf = {k: np.zeros(n) for k in ("x_d", "x_init", "x")}
        self.k = 0
        self.reference = None
        self.best = None
        if self.state_file and Path(self.state_file).exists():
            with np.load(self.state_file, allow_pickle=False) as z:
                self.learner.set_state({k: z[k] for k in z.files if k not in ("reference", "iterations")})
                self.reference = z["reference"]
                self.iterations = int(z["iterations"])

    def _x_r(self):
        if self.reference is None:
            return self.x_init
        return float(self.reference[min(self.k, len(self.reference) - 1)])

    def do_step(self, current_time, step_size):
        from reflearn.roles import Command, IterationRecord, LearningStopped
        from reflearn.metrics import tracking_metrics
        for name in self.buf:
            self.buf[name][self.k] = getattr(self, name)
        self.k += 1
        if self.k < len(self.buf["x"]):
            return True
        self.k = 0
        t = np.arange(len(self.buf["x"])) * self.sample_time
        x_r = self.buf["x_init"].copy() if self.reference is None else self.reference
        if self.reference is None:
            self.learner.start(t, self.buf["x_d"].copy(), Command(self.buf["x_init"].copy()))
        m = tracking_metrics(self.buf["x"], self.buf["x_d"])
        if self.best is None or m["e_rms"] < self.best[0]:
            self.best = (m["e_rms"], x_r.copy())
        if self.stopped:
            return True
        try:
            cmd = self.learner.update(IterationRecord(self.iterations + 1, t, self.buf["x_d"].copy(), x_r,
                                                      None, self.buf["x"].copy(), m))
            self.reference = cmd.x_r
            self.iterations += 1
        except LearningStopped as e:
            self.stopped = 1
            self.reference = self.best[1]
            self.log(f"learning stopped: {e}; playing the best reference (e_rms {self.best[0]:.4g} um)")
        if self.state_file:
            state = {k: v for k, v in self.learner.state().items() if isinstance(v, np.ndarray)}
            np.savez(self.state_file, reference=self.reference, iterations=self.iterations, **state)
        return True
