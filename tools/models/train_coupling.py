#!/usr/bin/env python3
"""Train the coupling classifier that `coupling_quality: { model: ... }` runs (issue 18):
seed 003's DC-Net, which classifies 32 overlapping vertical slices of a B-mode frame as
coupled (0) or decoupled (1); c_COM (eq. 3) is computed from its softmax.

1. Frames: `train_segmentation.py generate --task coupling --out DIR` runs the hepatic
   procedure against the simulator with `--labels`; each B-mode frame comes with its
   columns' true coupling (`NAME_coupling.png`, one row, 255 coupled). Held out: other
   hepatic variants and seeds, and seed 004's liver-tumour phantom (another surface).
   Nothing is hand-labelled.
2. Slices are cut as the skill cuts them (skills/src/perception/model.rs,
   `slice_windows`): slice i starts at floor(i s), s = width / 33, all round(2 s) wide.
   A slice is decoupled when the mean coupling of its columns is under a half (the
   column's grey blends tissue and air by its coupling, so under a half it is more
   air gap than tissue).
3. `train`: the DC-Net's shape (seed 003, Figure 4): four 3 x 3 convolutions, each
   followed by a leaky ReLU (alpha 0.05) and an anisotropic max pool (4 in depth and
   2 in width, then 2 x 2 and 2 x 1 as the slice gets small), then two dense layers
   with a ReLU and dropout 0.5 between them and a softmax. The paper's convolutions
   are 32, 32, 64 and 64 deep; these are half that (16, 16, 32, 32): a quarter of the
   multiply-adds (9 M a frame of 32 slices), and the held-out accuracy shows it is
   enough for the simulator's frames. The slice is resampled to 64 x 8 (depth x
   width), the paper's 8:1.
4. Export as ONNX (opset 13), node by node with onnx.helper.

The model's contract (skills/src/perception/model.rs `CouplingModel` checks it):
- input `slices`: float32 [32, 1, 64, 8], each slice resampled by area averaging,
  grey / 255;
- output `coupling`: float32 [32, 2], per slice the softmax over (coupled, decoupled).

Usage (from the repository's root, after `cargo build`):
    python3 tools/models/train_segmentation.py generate --task coupling --out target/coupling_data
    python3 tools/models/train_coupling.py train --data target/coupling_data --model models/coupling_dcnet.onnx
"""

import argparse
import json
import pathlib
import sys
import time

import numpy as np
from PIL import Image

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from train_segmentation import adam, area_weights, save_model  # noqa: E402  (written once, there)

SLICES = 32
H, W = 64, 8
ALPHA = 0.05
# name -> (in channels, out channels, pool (depth, width) after it)
CONVS = {"c1": (1, 16, (4, 2)), "c2": (16, 16, (4, 2)), "c3": (16, 32, (2, 2)), "c4": (32, 32, (2, 1))}
DENSE = {"d1": (32, 32), "d2": (32, 2)}


def slice_windows(width, n=SLICES):
    """(first column, width) of each slice, as the skill cuts them."""
    step = width / (n + 1)
    w = min(max(int(np.floor(2 * step + 0.5)), 1), width)
    return [(min(int(i * step), width - w), w) for i in range(n)]


def frame_slices(frame, coupling):
    """A frame's slices (SLICES x H x W, 0..1) and their labels (1: decoupled)."""
    height, width = frame.shape
    windows = slice_windows(width)
    wy = area_weights(height, H)
    wx = area_weights(windows[0][1], W)
    xs = np.stack([wy @ frame[:, x0 : x0 + w] @ wx.T for x0, w in windows])
    ys = np.array([coupling[x0 : x0 + w].mean() < 0.5 for x0, w in windows], np.int32)
    return xs.astype(np.float32), ys


def load_split(root):
    xs, ys, groups = [], [], []
    for path in sorted(pathlib.Path(root).glob("*/*_coupling.png")):
        frame = np.asarray(Image.open(str(path).replace("_coupling.png", ".png")), np.float64) / 255.0
        coupling = np.asarray(Image.open(path), np.float64)[0] / 255.0
        x, y = frame_slices(frame, coupling)
        xs.append(x)
        ys.append(y)
        groups.append(path.parent.name)
    return np.concatenate(xs)[:, None], np.concatenate(ys), groups


def init(seed):
    import jax
    import jax.numpy as jnp

    key = jax.random.PRNGKey(seed)
    params = {}
    for name, (cin, cout, _) in CONVS.items():
        key, k = jax.random.split(key)
        params[name] = {
            "w": jax.random.normal(k, (cout, cin, 3, 3), jnp.float32) * np.sqrt(2.0 / (cin * 9)),
            "b": jnp.zeros((cout,), jnp.float32),
        }
    for name, (cin, cout) in DENSE.items():
        key, k = jax.random.split(key)
        params[name] = {
            "w": jax.random.normal(k, (cin, cout), jnp.float32) * np.sqrt(2.0 / cin),
            "b": jnp.zeros((cout,), jnp.float32),
        }
    return params


def logits(params, x, dropout_key=None):
    import jax
    import jax.numpy as jnp

    for name, (_, _, (ph, pw)) in CONVS.items():
        p = params[name]
        x = jax.lax.conv_general_dilated(x, p["w"], (1, 1), ((1, 1), (1, 1)), dimension_numbers=("NCHW", "OIHW", "NCHW"))
        x = jax.nn.leaky_relu(x + p["b"][None, :, None, None], ALPHA)
        x = jax.lax.reduce_window(x, -jnp.inf, jax.lax.max, (1, 1, ph, pw), (1, 1, ph, pw), "VALID")
    x = x.reshape(x.shape[0], -1)
    x = jax.nn.relu(x @ params["d1"]["w"] + params["d1"]["b"])
    if dropout_key is not None:
        keep = jax.random.bernoulli(dropout_key, 0.5, x.shape)
        x = jnp.where(keep, x / 0.5, 0.0)
    return x @ params["d2"]["w"] + params["d2"]["b"]


def train(args):
    import jax
    import jax.numpy as jnp

    started = time.time()
    data = pathlib.Path(args.data)
    xs, ys, _ = load_split(data / "train")
    xv, yv, gv = load_split(data / "test")
    print(
        f"{len(xs)} training slices ({ys.mean():.2f} decoupled), {len(xv)} held-out slices "
        f"({time.time() - started:.0f} s to load)",
        flush=True,
    )

    def loss_fn(params, x, y, key):
        z = logits(params, x, key)
        return jnp.mean(jax.nn.logsumexp(z, axis=1) - jnp.take_along_axis(z, y[:, None], axis=1)[:, 0])

    step = adam(loss_fn)

    predict = jax.jit(lambda params, x: jax.nn.softmax(logits(params, x), axis=1)[:, 1])

    def held_out_accuracy(params):
        p = np.concatenate([np.asarray(predict(params, xv[i : i + 1024])) for i in range(0, len(xv), 1024)])
        return float(np.mean((p > 0.5) == (yv == 1)))

    rng = np.random.default_rng(args.seed)
    key = jax.random.PRNGKey(args.seed)
    params = init(args.seed)
    m = jax.tree.map(jnp.zeros_like, params)
    v = jax.tree.map(jnp.zeros_like, params)
    for t in range(1, args.steps + 1):
        idx = rng.integers(0, len(xs), args.batch)
        x, y = xs[idx].copy(), ys[idx]
        # Augmentation a scanner could show: a slice mirrored, another gain.
        flip = rng.random(args.batch) < 0.5
        x[flip] = x[flip][..., ::-1]
        x *= rng.uniform(0.7, 1.3, (args.batch, 1, 1, 1)).astype(np.float32)
        lr = args.lr * (0.5 * (1 + np.cos(np.pi * t / args.steps)))
        key, k = jax.random.split(key)
        params, m, v, loss = step(params, m, v, t, lr, jnp.asarray(x), jnp.asarray(y), k)
        if t % 250 == 0 or t == args.steps:
            print(
                f"step {t}: loss {float(loss):.4f}, held-out slice accuracy {held_out_accuracy(params):.4f}, "
                f"{time.time() - started:.0f} s",
                flush=True,
            )
    elapsed = time.time() - started
    export(params, pathlib.Path(args.model))
    summary = {
        "training_slices": int(len(xs)),
        "training_decoupled_fraction": round(float(ys.mean()), 4),
        "held_out_slices": int(len(xv)),
        "steps": args.steps,
        "batch": args.batch,
        "seed": args.seed,
        "training_s": round(elapsed),
        "held_out_slice_accuracy": round(held_out_accuracy(params), 4),
        "jax": jax.__version__,
        "data": str(args.data),
    }
    pathlib.Path(args.model).with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary), flush=True)


def export(params, path):
    from onnx import helper, numpy_helper

    nodes, inits = [], []

    def const(name, value):
        inits.append(numpy_helper.from_array(np.asarray(value, np.float32), name))
        return name

    x = "slices"
    for name, (_, _, (ph, pw)) in CONVS.items():
        w, b = const(f"{name}.w", params[name]["w"]), const(f"{name}.b", params[name]["b"])
        nodes += [
            helper.make_node("Conv", [x, w, b], [f"{name}.conv"], kernel_shape=[3, 3], pads=[1, 1, 1, 1]),
            helper.make_node("LeakyRelu", [f"{name}.conv"], [f"{name}.act"], alpha=ALPHA),
            helper.make_node("MaxPool", [f"{name}.act"], [f"{name}.pool"], kernel_shape=[ph, pw], strides=[ph, pw]),
        ]
        x = f"{name}.pool"
    nodes.append(helper.make_node("Flatten", [x], ["flat"], axis=1))
    x = "flat"
    for name in DENSE:
        w, b = const(f"{name}.w", params[name]["w"]), const(f"{name}.b", params[name]["b"])
        nodes.append(helper.make_node("Gemm", [x, w, b], [f"{name}.out"]))
        x = f"{name}.out"
        if name == "d1":
            nodes.append(helper.make_node("Relu", [x], ["d1.act"]))
            x = "d1.act"
    nodes.append(helper.make_node("Softmax", [x], ["coupling"], axis=1))
    save_model(
        nodes, inits, ("slices", [SLICES, 1, H, W]), ("coupling", [SLICES, 2]), path, "coupling_dcnet",
        "Per-slice probe-tissue coupling (seed 003's DC-Net), tools/models/train_coupling.py",
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train and export the DC-Net")
    t.add_argument("--data", default="target/coupling_data")
    t.add_argument("--model", default="models/coupling_dcnet.onnx")
    t.add_argument("--steps", type=int, default=3000)
    t.add_argument("--batch", type=int, default=256)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--seed", type=int, default=18)
    args = ap.parse_args()
    {"train": train}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
