"""Offline tools: synthetic data, training, ONNX export, evaluation and benchmarks."""
