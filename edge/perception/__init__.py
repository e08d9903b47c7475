"""Perception: ONNX model sessions, segmentation with the location prior, prune points."""
