#!/usr/bin/env python3
"""Reference outputs of the authors' MS-Transformer for hrapr's parity test.

Builds the authors' own module definitions (yolish/multi-scene-pose-transformer, `models/`)
for both variants, `MSTransPoseNet` (one pair of pose heads per scene) and `EMSTransPoseNet`
(shared heads, the layout of their released checkpoints), with the sizes of their 7Scenes
config and 4 scenes, over `efficientnet_pytorch`'s EfficientNet-B0 as their backbone file
holds. Every tensor of the `state_dict` is set by a formula of its name and index
(`formula_weights.py`) that the Rust test repeats, so no weight file is stored: the fixture
keeps the names, shapes and outputs only. Runs two formula-defined 224×224 images in eval mode, once letting the network
pick the scene and once with given scenes, and writes
`crates/hrapr-learn/tests/data/mstransformer_reference.json`.

    python3 -m venv /tmp/ptenv && /tmp/ptenv/bin/pip install torch numpy efficientnet_pytorch==0.7.1
    git clone https://github.com/yolish/multi-scene-pose-transformer /tmp/mst
    /tmp/ptenv/bin/python scripts/mstransformer_reference.py --repo /tmp/mst

torchvision is not needed: the authors' `pencoder.py` imports it only for a version check and
an ONNX-tracing helper, so a stand-in module answers those two.
"""
import argparse
import os
import sys
import tempfile
import types

import torch

sys.path.insert(0, os.path.dirname(__file__))
from formula_weights import fixed_images, set_formula_weights, write_fixture  # noqa: E402

SIZE = 224
SCENES = 4
BATCH = 2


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

    images = fixed_images(BATCH, SIZE)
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
        keys = set_formula_weights(model)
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
    write_fixture("mstransformer_reference.json", out)

if __name__ == "__main__":
    main()
