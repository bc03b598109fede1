"""The offline DNN of the method (Section 3): features, data from the plant, torch training, the
network as one object (ONNX, C weights), the onnxruntime generator, and the cache of trained models."""
