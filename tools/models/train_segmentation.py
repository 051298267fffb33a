#!/usr/bin/env python3
"""Train the segmentations that `segment_vessel: { model: ... }`,
`reconstruct_volume: { model: ... }` and `segment_tumor: { model: ... }` run (issue 18).

Seed 003 segments the hepatic vessel with a U-Net (Dice 0.887), seed 000 the carotid with
a VGG-UNet, seed 004 the tumour with a U-Net. This script makes such networks from
nothing hand-labelled, reproducibly:

1. `generate --task hepatic|carotid|tumor`: runs the task's procedure against the
   simulator (`sonotree run --frames DIR --frames-every 500 ms --labels`) on the
   training scans and the held-out ones (TASKS below: other phantom variants, other
   seeds); every B-mode frame written comes with its true lumen mask (255 lumen, 128
   unseen), and on the tumour phantoms its tumour mask.
2. `train`: a small U-Net (below), trained with Adam on BCE + soft Dice.
3. `export`: the trained network as ONNX (opset 13), built node by node with
   onnx.helper, so the graph is exactly the one written here.

The held-out frames are scored by `sonotree score-segmentation`, the code path the
skills run, against the classical method on the same frames.

Why JAX and not PyTorch: the CPU build of PyTorch comes from download.pytorch.org,
which this machine cannot reach, and PyPI's Linux wheel brings CUDA (about 3 GB of
nvidia packages). jax and jaxlib from PyPI are CPU-only (about 100 MB). The network
is small enough that writing its ONNX graph by hand is shorter than an exporter.

The model's contract (skills/src/perception/model.rs checks it at load):
- input `frame`: float32 [1, 1, 256, 256], the B-mode frame resampled to 256 x 256 by
  area averaging, grey / 255;
- output `lumen` (`tumor`): float32 [1, 1, 128, 128], the probability that each cell is
  lumen (tumour), each cell covering (frame width / 128) x (frame height / 128) pixels.

Usage (from the repository's root, after `cargo build`):
    python3 tools/models/train_segmentation.py generate --task hepatic --out target/seg_data
    python3 tools/models/train_segmentation.py train --data target/seg_data --model models/vessel_unet.onnx
    python3 tools/models/train_segmentation.py generate --task carotid --out target/seg_carotid
    python3 tools/models/train_segmentation.py train --data target/seg_carotid --model models/carotid_unet.onnx
    python3 tools/models/train_segmentation.py generate --task tumor --out target/seg_tumor
    python3 tools/models/train_segmentation.py train --data target/seg_tumor --label tumor --model models/tumor_unet.onnx
"""

import argparse
import concurrent.futures
import json
import pathlib
import subprocess
import sys
import time

import numpy as np
from PIL import Image

IN = 256
OUT = 128

# Per task, the procedure whose scans give the frames, and the scans: training
# (scenario, seed, extra `--set`s) and held out (other scenarios, other seeds).
HEPATIC = [
    "breathing_3mm", "curved_surface", "deep", "flat_surface", "long_turn", "narrow", "shallow", "steep_branch",
    "wide",
]
CAROTID = ["angle_narrow", "angle_wide", "deep_25mm", "ica_dives_2mm", "ica_left", "shallow_15mm", "stenosis_50",
           "stenosis_far"]
HEPATIC_TRAIN = [
    (f"scenarios/study_hepatic/{name}.yaml", seed, [f"kinematics={kin}"])
    for name in HEPATIC for seed in (1, 2) for kin in ("fused", "raw")
]
HEPATIC_TEST = [
    (f"scenarios/{name}.yaml", seed, ["kinematics=fused"])
    for name in ["hepatic_branched", "study_hepatic/breathing_8mm", "study_hepatic/shallow_branch",
                 "study_hepatic/steep_deep_breathing", "study_hepatic/tight_turn"]
    for seed in (71, 72)
]
# Seed 004's margin phantoms (scenarios/study_marking, bench/marking_phantoms.py): each
# shape held out has a kin in training (three lobes / two, x edge / y edge, 10 mm / 20 mm,
# 12 mm deep / 4 mm), and the presets are held out whole.
TUMOR_TRAIN = ["cylinder_100mm", "edge_y-33", "elongated", "flat", "irregular_two_lobes", "large_20mm",
               "shallow_4mm", "tight_sphere_90mm"]
TUMOR_TEST = ["study_marking/deep_12mm", "study_marking/edge_x35", "study_marking/irregular_three_lobes",
              "study_marking/small_10mm", "liver_tumor_left", "liver_tumor_peak", "liver_tumor_right"]
TASKS = {
    # Seed 003's hepatic vessel (models/vessel_unet.onnx): 9 phantom variants x 2 seeds x both kinematics.
    "hepatic": {"procedure": "procedures/hepatic_vessel_following.yaml", "train": HEPATIC_TRAIN, "test": HEPATIC_TEST},
    # Seed 003's DC-Net (models/coupling_dcnet.onnx, tools/models/train_coupling.py): the
    # hepatic scans; held out, the hepatic ones above and the liver-tumour phantom of
    # seed 004 (another surface, another organ texture) scanned by its planning procedure.
    "coupling": {
        "procedure": "procedures/hepatic_vessel_following.yaml",
        "train": HEPATIC_TRAIN,
        "test": HEPATIC_TEST + [
            (f"scenarios/{name}.yaml", 71, [], "procedures/tumor_margin_plan.yaml")
            for name in ["liver_tumor_left", "liver_tumor_peak", "liver_tumor_right"]
        ],
    },
    # Seed 000's carotid (models/carotid_unet.onnx): 8 neck variants x 3 seeds.
    "carotid": {
        "procedure": "procedures/tcar_catheter_insertion.yaml",
        "train": [(f"scenarios/study_tcar/{name}.yaml", seed, []) for name in CAROTID for seed in (1, 2, 3)],
        "test": [
            (f"scenarios/{name}.yaml", 71, [])
            for name in ["tcar_carotid", "study_tcar/combined", "study_tcar/ica_rises_1mm", "study_tcar/stenosis_70",
                         "study_tcar/stenosis_near"]
        ],
    },
    # Seed 004's tumour (models/tumor_unet.onnx): 8 margin phantoms x 2 seeds x both
    # kinematics, scanned by the margin plan (three passes).
    "tumor": {
        "procedure": "procedures/tumor_margin_plan.yaml",
        "label": "tumor",
        "train": [(f"scenarios/study_marking/{name}.yaml", seed, [f"kinematics={kin}"])
                  for name in TUMOR_TRAIN for seed in (1, 2) for kin in ("fused", "raw")],
        "test": [(f"scenarios/{name}.yaml", 71, ["kinematics=fused"]) for name in TUMOR_TEST],
    },
}


def run_one(binary, procedure, every, out, scenario, seed, sets, own_procedure=None):
    """One scan (a scan may name a procedure of its own), a frame every `every`."""
    procedure = own_procedure or procedure
    name = "_".join([pathlib.Path(scenario).stem, f"s{seed}"] + [v.split("=")[1] for v in sets])
    target = out / name
    if (target / "done").exists():
        return name, int((target / "done").read_text() or 0)
    target.mkdir(parents=True, exist_ok=True)
    cmd = [
        binary, "run", procedure, "-q", "--scenario", scenario, "--seed", str(seed),
        "--frames", str(target), "--frames-every", every, "--labels",
        "--report", str(target / "report.json"), "--max-time", "240 s",
    ]
    for v in sets:
        cmd += ["--set", v]
    code = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
    (target / "done").write_text(str(code))
    return name, code


def generate(args):
    task = TASKS[args.task]
    out = pathlib.Path(args.out)
    for split in ("train", "test"):
        d = out / split
        d.mkdir(parents=True, exist_ok=True)
        with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
            every = task.get("every", "500 ms")
            jobs = [pool.submit(run_one, args.binary, task["procedure"], every, d, *r) for r in task[split]]
            for j in concurrent.futures.as_completed(jobs):
                name, code = j.result()
                frames = len(list((d / name).glob(f"*_{task.get('label', 'lumen')}.png")))
                print(f"{split}/{name}: exit {code}, {frames} labelled frames", flush=True)


def area_weights(n_in, n_out):
    """Matrix (n_out x n_in): each output cell the mean of the input pixels its
    footprint covers, with fractional weights at its edges (what the skill does)."""
    w = np.zeros((n_out, n_in), np.float64)
    scale = n_in / n_out
    for o in range(n_out):
        lo, hi = o * scale, (o + 1) * scale
        for i in range(int(np.floor(lo)), min(n_in, int(np.ceil(hi)))):
            w[o, i] = min(hi, i + 1) - max(lo, i)
        w[o] /= w[o].sum()
    return w


def resample(img, h, w):
    wy = area_weights(img.shape[0], h)
    wx = area_weights(img.shape[1], w)
    return wy @ img.astype(np.float64) @ wx.T


def load_split(root, label="lumen"):
    xs, ys = [], []
    for mask_path in sorted(pathlib.Path(root).glob(f"*/*_{label}.png")):
        frame = np.asarray(Image.open(str(mask_path).replace(f"_{label}.png", ".png")), np.float64) / 255.0
        # 255: lumen (tumour); 128: nothing can be seen there (decoupled, a bone's
        # shadow), trained as none (the network must not make one up); 0: tissue.
        mask = (np.asarray(Image.open(mask_path)) == 255).astype(np.float64)
        xs.append(resample(frame, IN, IN).astype(np.float32))
        ys.append(resample(mask, OUT, OUT).astype(np.float32))
    return np.stack(xs)[:, None], np.stack(ys)[:, None]


# The network, written once against an `ops` backend (JAX to train, ONNX to
# export): a small U-Net whose first two layers are strided (256 -> 128 -> 64),
# two levels below them, skips by concatenation, about 12 M multiply-adds
# (under 5 ms a frame in tract on one core here: BENCHMARKS.md).
# LAYERS: name -> (in channels, out channels, kernel, stride).
LAYERS = {
    "s1": (1, 8, 3, 2),     # 256 -> 128
    "s2": (8, 12, 3, 2),    # 128 -> 64
    "e3": (12, 16, 3, 1),   # after max-pool: 32
    "b": (16, 16, 3, 1),    # after max-pool: 16
    "b2": (16, 16, 3, 1),
    "d3": (32, 12, 3, 1),   # up to 32, with e3
    "d2": (24, 8, 1, 1),    # up to 64, with s2
    "head": (16, 1, 1, 1),  # up to 128, with s1: the lumen's logit
}


def unet(ops, x):
    s1 = ops.relu(ops.conv("s1", x))
    s2 = ops.relu(ops.conv("s2", s1))
    e3 = ops.relu(ops.conv("e3", ops.pool(s2)))
    b = ops.relu(ops.conv("b2", ops.relu(ops.conv("b", ops.pool(e3)))))
    d3 = ops.relu(ops.conv("d3", ops.cat(ops.up(b), e3)))
    d2 = ops.relu(ops.conv("d2", ops.cat(ops.up(d3), s2)))
    return ops.conv("head", ops.cat(ops.up(d2), s1))


def init(seed):
    import jax
    import jax.numpy as jnp

    key = jax.random.PRNGKey(seed)
    params = {}
    for name, (cin, cout, size, _) in LAYERS.items():
        key, k = jax.random.split(key)
        std = np.sqrt(2.0 / (cin * size * size))
        params[name] = {
            "w": jax.random.normal(k, (cout, cin, size, size), jnp.float32) * std,
            "b": jnp.zeros((cout,), jnp.float32),
        }
    return params


class JaxOps:
    def __init__(self, params):
        self.params = params

    def conv(self, name, x):
        import jax

        p, (_, _, size, stride) = self.params[name], LAYERS[name]
        pad = (size - 1) // 2
        y = jax.lax.conv_general_dilated(
            x, p["w"], (stride, stride), ((pad, pad), (pad, pad)), dimension_numbers=("NCHW", "OIHW", "NCHW")
        )
        return y + p["b"][None, :, None, None]

    def relu(self, x):
        import jax

        return jax.nn.relu(x)

    def pool(self, x):
        import jax
        import jax.numpy as jnp

        return jax.lax.reduce_window(x, -jnp.inf, jax.lax.max, (1, 1, 2, 2), (1, 1, 2, 2), "VALID")

    def up(self, x):
        import jax.numpy as jnp

        return jnp.repeat(jnp.repeat(x, 2, axis=2), 2, axis=3)

    def cat(self, a, b):
        import jax.numpy as jnp

        return jnp.concatenate([a, b], axis=1)


def forward(params, x):
    return unet(JaxOps(params), x)


def adam(loss_fn):
    """One jitted Adam step on `loss_fn(params, *batch)`:
    step(params, m, v, t, lr, *batch) -> (params, m, v, loss)."""
    import jax
    import jax.numpy as jnp

    b1, b2, eps = 0.9, 0.999, 1e-8

    @jax.jit
    def step(params, m, v, t, lr, *batch):
        loss, g = jax.value_and_grad(loss_fn)(params, *batch)
        m = jax.tree.map(lambda m, g: b1 * m + (1 - b1) * g, m, g)
        v = jax.tree.map(lambda v, g: b2 * v + (1 - b2) * g * g, v, g)
        mh = jax.tree.map(lambda m: m / (1 - b1**t), m)
        vh = jax.tree.map(lambda v: v / (1 - b2**t), v)
        params = jax.tree.map(lambda p, m, v: p - lr * m / (jnp.sqrt(v) + eps), params, mh, vh)
        return params, m, v, loss

    return step


def train(args):
    import jax
    import jax.numpy as jnp

    started = time.time()
    data = pathlib.Path(args.data)
    xs, ys = load_split(data / "train", args.label)
    xv, yv = load_split(data / "test", args.label)
    print(f"{len(xs)} training frames, {len(xv)} held-out frames ({time.time() - started:.0f} s to load)", flush=True)

    def loss_fn(params, x, y):
        logits = forward(params, x)
        bce = jnp.mean(jnp.maximum(logits, 0) - logits * y + jnp.log1p(jnp.exp(-jnp.abs(logits))))
        p = jax.nn.sigmoid(logits)
        dice = 1 - (2 * jnp.sum(p * y) + 1) / (jnp.sum(p) + jnp.sum(y) + 1)
        return bce + dice

    step = adam(loss_fn)

    predict = jax.jit(lambda params, x: jax.nn.sigmoid(forward(params, x)))

    def held_out_dice(params):
        inter = total = 0.0
        for i in range(0, len(xv), 32):
            p = np.asarray(predict(params, xv[i : i + 32])) > 0.5
            t = yv[i : i + 32] > 0.5
            inter += np.sum(p & t)
            total += np.sum(p) + np.sum(t)
        return 2 * inter / max(total, 1)

    rng = np.random.default_rng(args.seed)
    params = init(args.seed)
    m = jax.tree.map(jnp.zeros_like, params)
    v = jax.tree.map(jnp.zeros_like, params)
    for t in range(1, args.steps + 1):
        idx = rng.integers(0, len(xs), args.batch)
        x, y = xs[idx].copy(), ys[idx].copy()
        # Augmentation a scanner could show: mirrored left-right, another gain.
        flip = rng.random(args.batch) < 0.5
        x[flip], y[flip] = x[flip][..., ::-1], y[flip][..., ::-1]
        x *= rng.uniform(0.75, 1.25, (args.batch, 1, 1, 1)).astype(np.float32)
        lr = args.lr * (0.5 * (1 + np.cos(np.pi * t / args.steps)))
        params, m, v, loss = step(params, m, v, t, lr, jnp.asarray(x), jnp.asarray(y))
        if t % 250 == 0 or t == args.steps:
            print(
                f"step {t}: loss {float(loss):.4f}, held-out Dice (128 grid) {held_out_dice(params):.3f}, "
                f"{time.time() - started:.0f} s",
                flush=True,
            )
    elapsed = time.time() - started
    export(params, pathlib.Path(args.model), args.label)
    summary = {
        "label": args.label,
        "training_frames": int(len(xs)),
        "held_out_frames": int(len(xv)),
        "steps": args.steps,
        "batch": args.batch,
        "seed": args.seed,
        "training_s": round(elapsed),
        "held_out_dice_128_grid": round(float(held_out_dice(params)), 4),
        "jax": jax.__version__,
        "data": str(args.data),
    }
    pathlib.Path(args.model).with_suffix(".json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary), flush=True)


class OnnxOps:
    """The same network as ONNX nodes (opset 13); tensors are names."""

    def __init__(self, params):
        from onnx import numpy_helper

        self.params, self.nodes, self.n = params, [], 0
        self.inits = [numpy_helper.from_array(np.array([1, 1, 2, 2], np.float32), "up.scales")]

    def node(self, op, inputs, **attrs):
        from onnx import helper

        self.n += 1
        out = f"{op.lower()}{self.n}"
        self.nodes.append(helper.make_node(op, inputs, [out], **attrs))
        return out

    def conv(self, name, x):
        from onnx import numpy_helper

        _, _, size, stride = LAYERS[name]
        pad = (size - 1) // 2
        self.inits.append(numpy_helper.from_array(np.asarray(self.params[name]["w"], np.float32), f"{name}.w"))
        self.inits.append(numpy_helper.from_array(np.asarray(self.params[name]["b"], np.float32), f"{name}.b"))
        return self.node(
            "Conv", [x, f"{name}.w", f"{name}.b"], kernel_shape=[size, size], strides=[stride, stride], pads=[pad] * 4
        )

    def relu(self, x):
        return self.node("Relu", [x])

    def pool(self, x):
        return self.node("MaxPool", [x], kernel_shape=[2, 2], strides=[2, 2])

    def up(self, x):
        return self.node(
            "Resize", [x, "", "up.scales"], mode="nearest", coordinate_transformation_mode="asymmetric",
            nearest_mode="floor",
        )

    def cat(self, a, b):
        return self.node("Concat", [a, b], axis=1)


def export(params, path, label="lumen"):
    from onnx import helper

    ops = OnnxOps(params)
    logits = unet(ops, "frame")
    ops.nodes.append(helper.make_node("Sigmoid", [logits], [label]))
    name, doc = {
        "lumen": ("vessel_unet", "Vessel lumen segmentation of B-mode frames (seed 003's U-Net)"),
        "tumor": ("tumor_unet", "Tumour segmentation of B-mode frames (seed 004's U-Net)"),
    }[label]
    save_model(
        ops.nodes, ops.inits, ("frame", [1, 1, IN, IN]), (label, [1, 1, OUT, OUT]), path, name,
        f"{doc}, tools/models/train_segmentation.py",
    )


def save_model(nodes, inits, frame, output, path, name, doc):
    """A graph of float32 `frame` -> `output` ((name, shape) each) saved as an ONNX
    model (opset 13), checked first."""
    import onnx
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        nodes,
        name,
        [helper.make_tensor_value_info(frame[0], TensorProto.FLOAT, frame[1])],
        [helper.make_tensor_value_info(output[0], TensorProto.FLOAT, output[1])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], producer_name="sonotree")
    model.doc_string = doc
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    print(f"wrote {path} ({path.stat().st_size} bytes)", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="labelled frames from the simulator")
    g.add_argument("--task", choices=sorted(TASKS), default="hepatic")
    g.add_argument("--out", default="target/seg_data")
    g.add_argument("--binary", default="target/debug/sonotree")
    g.add_argument("--jobs", type=int, default=2)
    t = sub.add_parser("train", help="train and export the U-Net")
    t.add_argument("--data", default="target/seg_data")
    t.add_argument("--model", default="models/vessel_unet.onnx")
    t.add_argument("--label", choices=["lumen", "tumor"], default="lumen", help="the masks to train on")
    t.add_argument("--steps", type=int, default=3000)
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--seed", type=int, default=18)
    args = ap.parse_args()
    {"generate": generate, "train": train}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
