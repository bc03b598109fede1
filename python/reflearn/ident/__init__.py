"""Linear models of the closed loop identified from one run on the plant: `model` (the FIR model,
its frequency response, bandwidth, delay, files), `fit` (regularised least squares, and the
nonparametric frequency response with coherence), `lifted` (the model as a Toeplitz operator:
FFT products and conjugate gradients, no N x N matrix; LiftedCoupled the k x k block of them), `coupled`
(the k x k closed loop of a multi-axis stage: one FIR model per reference -> position channel)."""
