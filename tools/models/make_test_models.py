#!/usr/bin/env python3
"""The small ONNX files the tests load (tests/data/models/), made once and committed:

- `untrained_unet.onnx`: the shipped network's graph with its initial (untrained)
  weights: a valid model that decides otherwise than models/vessel_unet.onnx
  (a replay with it diverges);
- `rgb_input.onnx`: a one-layer model taking [1, 3, 256, 256], which
  `segment_vessel` must refuse at check time (it gives one grey frame).

Usage: python3 tools/models/make_test_models.py
"""

import pathlib
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import train_segmentation  # noqa: E402

OUT = pathlib.Path("tests/data/models")


def rgb_input():
    w = numpy_helper.from_array(np.full((1, 3, 3, 3), 0.1, np.float32), "w")
    graph = helper.make_graph(
        [helper.make_node("Conv", ["frame", "w"], ["lumen"], kernel_shape=[3, 3], pads=[1, 1, 1, 1])],
        "rgb_input",
        [helper.make_tensor_value_info("frame", TensorProto.FLOAT, [1, 3, 256, 256])],
        [helper.make_tensor_value_info("lumen", TensorProto.FLOAT, [1, 1, 256, 256])],
        [w],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], producer_name="sonotree-tests")
    onnx.checker.check_model(model)
    onnx.save(model, str(OUT / "rgb_input.onnx"))


if __name__ == "__main__":
    OUT.mkdir(parents=True, exist_ok=True)
    train_segmentation.export(train_segmentation.init(7), OUT / "untrained_unet.onnx")
    rgb_input()
    print(f"wrote {OUT}/untrained_unet.onnx and {OUT}/rgb_input.onnx")
