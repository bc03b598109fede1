"""pythonfmu script: the offline DNN generator as an FMU (input x_d [um], output x_r [um]).

The ONNX model and its metadata are in the FMU's resources/model/. x_r lags x_d by
`delay_samples` (the 8-sample look-ahead plus one for the central difference, plus one for
the co-simulation step): the x_r output after the step from t_k is x_r_off(k - 9), i.e. it
belongs to t_{k+1 - delay_samples}. Until then the output is the first x_d.
"""
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real


class ReflearnDnnGenerator(Fmi2Slave):
    author = "reflearn"
    description = "Offline DNN reference generator (Li et al. 2022, Section 3): x_d -> x_r, onnxruntime inside"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        from reflearn.dnn import DESIRED_DELAY, DesiredFeatureStream, DnnGenerator
        self.generator = DnnGenerator(Path(self.resources) / "model")
        self.stream = DesiredFeatureStream(self.generator.sample_time)
        self.x_d = 0.0
        self.x_r = 0.0
        self.delay_samples = DESIRED_DELAY + 1
        self.first = None
        self.register_variable(Real("x_d", causality=Fmi2Causality.input, description="desired position [um]"))
        self.register_variable(Real("x_r", causality=Fmi2Causality.output, initial=Fmi2Initial.exact,
                                    description="reference for the closed loop [um], delay_samples late"))
        self.register_variable(Integer("delay_samples", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed,
                                       description="x_r output lag behind x_d input, in samples"))

    def do_step(self, current_time, step_size):
        if abs(step_size - self.generator.sample_time) > 1e-12:
            return False
        if self.first is None:
            self.first = self.x_d
            self.x_r = self.x_d
        feats = self.stream.push(self.x_d)
        if feats is not None:
            self.x_r = float(self.generator.predict(feats)[0])
        return True
