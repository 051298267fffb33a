#!/usr/bin/env python3
"""tract against onnxruntime (tests/learned_perception.rs): run MODEL in onnxruntime on
the inputs in INPUT (little-endian float32, N inputs of the model's fixed input shape:
[1, 1, H, W] frames for a segmentation, [S, 1, H, W] slices for a coupling classifier)
and compare with tract's outputs in OUTPUT (float32, N outputs of the model's output
shape). Exit 1 when any value differs by 1e-4 or more.

Usage: onnx_crosscheck.py MODEL INPUT OUTPUT
"""

import sys

import numpy as np
import onnxruntime

model, inputs, outputs = sys.argv[1], sys.argv[2], sys.argv[3]
session = onnxruntime.InferenceSession(model, providers=["CPUExecutionProvider"])
spec = session.get_inputs()[0]
x = np.fromfile(inputs, "<f4").reshape(-1, *spec.shape)
tract = np.fromfile(outputs, "<f4").reshape(len(x), -1)
worst = 0.0
for i, one in enumerate(x):
    ort = session.run(None, {spec.name: one})[0].reshape(-1)
    worst = max(worst, float(np.max(np.abs(ort - tract[i]))))
print(f"{len(x)} frames: largest difference between tract and onnxruntime {worst:.2e}")
sys.exit(0 if worst < 1e-4 else 1)
