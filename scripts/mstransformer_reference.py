#!/usr/bin/env python3
"""Reference outputs of the authors' MS-Transformer for hrapr's parity test.

Builds the authors' own module definitions (yolish/multi-scene-pose-transformer, `models/`)
for both variants, `MSTransPoseNet` (one pair of pose heads per scene) and `EMSTransPoseNet`
(shared heads, the layout of their released checkpoints), with the sizes of their 7Scenes
config and 4 scenes, over `efficientnet_pytorch`'s EfficientNet-B0 as their backbone file
holds. Every tensor of the `state_dict` is set by a formula of its name and index (below) that
the Rust test repeats, so no weight file is stored: the fixture keeps the names, shapes and
outputs only. Runs two formula-defined 224×224 images in eval mode, once letting the network
pick the scene and once with given scenes, and writes
`crates/hrapr-learn/tests/data/mstransformer_reference.json`.

    python3 -m venv /tmp/ptenv && /tmp/ptenv/bin/pip install torch numpy efficientnet_pytorch==0.7.1
    git clone https://github.com/yolish/multi-scene-pose-transformer /tmp/mst
    /tmp/ptenv/bin/python scripts/mstransformer_reference.py --repo /tmp/mst

torchvision is not needed: the authors' `pencoder.py` imports it only for a version check and
an ONNX-tracing helper, so a stand-in module answers those two.
"""
import argparse
import json
import math
import os
import sys
import tempfile
import types
import zlib

import numpy as np
import torch

SIZE = 224
SCENES = 4
BATCH = 2


def splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64's output function on uint64 (wrapping arithmetic)."""
    z = x + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def formula_values(name: str, shape) -> torch.Tensor:
    """The value of every element of tensor `name`, index i in row-major order:

    u_i = splitmix64(crc32(name) · 2³² + i) >> 11, scaled to [-1, 1) (u / 2⁵² − 1), and
    running_var: 0.35·(1 + 0.25·u), running_mean: 0.1·u, other 1-D `weight`: 1 + 0.1·u, other 1-D:
    0.05·u, tensors of 2 or more dimensions: sqrt(3 / fan_in)·u with fan_in = numel / shape[0]
    (so every layer keeps its input's scale; the variances' 0.35 keeps the images' differences
    alive through B0's 16 blocks, where 1 fades them to 1e-5 and 0.3 blows them up). Computed
    in float64, stored as float32.
    """
    n = 1
    for s in shape:
        n *= s
    seed = np.uint64(zlib.crc32(name.encode())) << np.uint64(32)
    with np.errstate(over="ignore"):
        bits = splitmix64(seed + np.arange(n, dtype=np.uint64)) >> np.uint64(11)
    u = torch.from_numpy(bits.astype(np.float64) / 2.0**52 - 1.0)
    leaf = name.rsplit(".", 1)[-1]
    if leaf == "running_var":
        v = 0.35 * (1.0 + 0.25 * u)
    elif leaf == "running_mean":
        v = 0.1 * u
    elif len(shape) == 1 and leaf == "weight":
        v = 1.0 + 0.1 * u
    elif len(shape) <= 1:
        v = 0.05 * u
    else:
        v = math.sqrt(3.0 / (n / shape[0])) * u
    return v.reshape(shape).float()


def fixed_images() -> torch.Tensor:
    """x[b, c, y, x] = sin(0.05·(b+1)·x·(c+1) + 0.07·y) · cos(0.03·(x+y)/(b+1) + c)."""
    b = torch.arange(BATCH, dtype=torch.float64).reshape(BATCH, 1, 1, 1)
    c = torch.arange(3, dtype=torch.float64).reshape(1, 3, 1, 1)
    y = torch.arange(SIZE, dtype=torch.float64).reshape(1, 1, SIZE, 1)
    x = torch.arange(SIZE, dtype=torch.float64).reshape(1, 1, 1, SIZE)
    return (torch.sin(0.05 * (b + 1) * x * (c + 1) + 0.07 * y) * torch.cos(0.03 * (x + y) / (b + 1) + c)).float()


def import_authors(repo: str):
    # Stand-in for torchvision: pencoder.py compares its version and calls `_is_tracing`.
    tv = types.ModuleType("torchvision")
    tv.__version__ = "0.9.0"
    tv._is_tracing = lambda: False
    sys.modules.setdefault("torchvision", tv)
    sys.path.insert(0, repo)
    from models.transposenet.MSTransPoseNet import MSTransPoseNet
    from models.transposenet.EMSTransPoseNet import EMSTransPoseNet
    return MSTransPoseNet, EMSTransPoseNet


def authors_model(cls):
    """`cls(config(), path)` over a randomly initialised efficientnet_pytorch B0: their Backbone
    torch.load()s a whole pickled EfficientNet from `path`, so one is saved for it."""
    from efficientnet_pytorch import EfficientNet

    path = os.path.join(tempfile.mkdtemp(), "efficient-net-b0.pth")
    torch.save(EfficientNet.from_name("efficientnet-b0"), path)
    torch_load = torch.load
    torch.load = lambda *a, **k: torch_load(*a, **{**k, "weights_only": False})
    try:
        return cls(config(), path)
    finally:
        torch.load = torch_load


def config() -> dict:
    """The authors' 7Scenes_config.json values (their `nheads` key is never read: 8 heads)."""
    return {
        "num_scenes": SCENES,
        "num_t_encoder_layers": 6,
        "num_t_decoder_layers": 6,
        "num_rot_encoder_layers": 4,
        "num_rot_decoder_layers": 4,
        "dim_feedforward": 256,
        "hidden_dim": 256,
        "dropout": 0.1,
        "nheads": 4,
        "reduction": ["reduction_4", "reduction_3"],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repo", required=True, help="a checkout of yolish/multi-scene-pose-transformer")
    args = ap.parse_args()
    torch.set_num_threads(2)
    ms_cls, ems_cls = import_authors(os.path.abspath(args.repo))

    images = fixed_images()
    given = [2, 1]
    out = {
        "source": "yolish/multi-scene-pose-transformer models/ (MSTransPoseNet, EMSTransPoseNet), "
        "efficientnet_pytorch 0.7.1 EfficientNet-B0",
        "torch": torch.__version__,
        "config": config(),
        "image_size": SIZE,
        "given_scenes": given,
        "variants": {},
    }
    for variant, cls in [("per-scene", ms_cls), ("shared", ems_cls)]:
        model = authors_model(cls)
        assert model.transformer_t.nhead == 8, "the authors' transformer takes `nhead`, not `nheads`"
        state = model.state_dict()
        keys = []
        for name, t in state.items():
            if name.endswith("num_batches_tracked"):
                keys.append({"name": name, "shape": list(t.shape), "dtype": "int64"})
                continue
            state[name] = formula_values(name, list(t.shape))
            keys.append({"name": name, "shape": list(t.shape), "dtype": "float32"})
        model.load_state_dict(state)
        model.eval()
        with torch.no_grad():
            free = model({"img": images, "scene": None})
            forced = model({"img": images, "scene": torch.tensor(given)})
        free_scenes = free["scene_log_distr"].argmax(dim=1).tolist()
        out["variants"][variant] = {
            "keys": keys,
            "pose": [[round(float(v), 7) for v in row] for row in free["pose"]],
            "scene_log_probs": [[round(float(v), 7) for v in row] for row in free["scene_log_distr"]],
            "scenes": free_scenes,
            "pose_given_scenes": [[round(float(v), 7) for v in row] for row in forced["pose"]],
        }
        print(f"{variant}: {len(keys)} tensors, scenes {free_scenes}, pose[0] {free['pose'][0].tolist()}",
              file=sys.stderr)
    dst = os.path.join(os.path.dirname(__file__), "..", "crates", "hrapr-learn", "tests", "data",
                       "mstransformer_reference.json")
    with open(dst, "w") as f:
        json.dump(out, f)
    print(f"wrote {os.path.normpath(dst)}", file=sys.stderr)


if __name__ == "__main__":
    main()
