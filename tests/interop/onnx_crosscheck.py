#!/usr/bin/env python3
"""tract against onnxruntime (tests/learned_perception.rs): run MODEL in onnxruntime on
the frames in INPUT (little-endian float32, [N, 1, H, W]) and compare with tract's outputs in
OUTPUT (float32, N outputs of the model's output shape). Exit 1 when any value differs by
1e-4 or more.

Usage: onnx_crosscheck.py MODEL INPUT OUTPUT H W
"""

import sys

import numpy as np
import onnxruntime

model, inputs, outputs, h, w = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
session = onnxruntime.InferenceSession(model, providers=["CPUExecutionProvider"])
x = np.fromfile(inputs, "<f4").reshape(-1, 1, 1, h, w)
tract = np.fromfile(outputs, "<f4").reshape(len(x), -1)
name = session.get_inputs()[0].name
worst = 0.0
for i, frame in enumerate(x):
    ort = session.run(None, {name: frame})[0].reshape(-1)
    worst = max(worst, float(np.max(np.abs(ort - tract[i]))))
print(f"{len(x)} frames: largest difference between tract and onnxruntime {worst:.2e}")
sys.exit(0 if worst < 1e-4 else 1)
