#!/usr/bin/env python3
"""onnxruntime beside tract on a shipped model (issue 18; BENCHMARKS.md): by default
models/vessel_unet.onnx on one 256 x 256 input (models/coupling_dcnet.onnx: one frame's
32 slices), one thread (as tract runs it in the skill), the median of 500 runs after 50
of warm-up; `cargo bench -p sonotree-skills --bench segmentation` gives tract's figure on
the same models.

Usage: python3 bench/onnx_same_frames.py [MODEL]   (pip install onnxruntime==1.32.0)
"""

import statistics
import sys
import time

import numpy as np
import onnxruntime

model = sys.argv[1] if len(sys.argv) > 1 else "models/vessel_unet.onnx"
options = onnxruntime.SessionOptions()
options.intra_op_num_threads = 1
options.inter_op_num_threads = 1
session = onnxruntime.InferenceSession(model, options, providers=["CPUExecutionProvider"])
spec = session.get_inputs()[0]
name = spec.name
x = np.random.default_rng(1).random(spec.shape, np.float32)
for _ in range(50):
    session.run(None, {name: x})
times = []
for _ in range(500):
    t = time.perf_counter()
    session.run(None, {name: x})
    times.append(time.perf_counter() - t)
print(f"onnxruntime {onnxruntime.__version__}, 1 thread: median {statistics.median(times) * 1e3:.3f} ms, "
      f"p95 {sorted(times)[int(0.95 * len(times))] * 1e3:.3f} ms per input of {spec.shape}")
