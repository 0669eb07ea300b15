"""Models: the shipped ONNX defaults, their reproducible build, and converters of official weights.

Serving code only needs :mod:`cloudvision_vps.server.engine.registry` (no torch, no onnxruntime at import).
Building (``cloudvision models build``) and the converters need torch and onnx (``[train]``).
"""
