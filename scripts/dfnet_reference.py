#!/usr/bin/env python3
"""Reference outputs of the authors' DFNet for hrapr's parity test.

Builds the authors' own module definition (ActiveVisionLab/DFNet, `script/feature/dfnet.py`,
class `DFNet`: VGG-16 encoder, adaptation layers at conv1_2 / conv3_3 / conv5_3, `fc_pose`)
with every tensor of its `state_dict` set by a formula of its name and index
(`formula_weights.py`, repeated by the Rust test), runs two formula-defined images in eval mode
and writes `crates/hrapr-learn/tests/data/dfnet_reference.json`: the `state_dict`'s names and
shapes, the poses, and a sample of the three feature maps (every pixel of channels 0, 37 and
127, and every channel's mean over the pixels) at a small upsampled size.

    python3 -m venv /tmp/ptenv && /tmp/ptenv/bin/pip install torch torchvision numpy
    git clone https://github.com/ActiveVisionLab/DFNet /tmp/dfnet
    /tmp/ptenv/bin/python scripts/dfnet_reference.py --repo /tmp/dfnet

Their constructor calls `torchvision.models.vgg16(pretrained=True)`, which downloads ImageNet
weights; the script hands it an untrained VGG-16 instead (every tensor is overwritten anyway).
"""
import argparse
import os
import sys

import torch
import torchvision

sys.path.insert(0, os.path.dirname(__file__))
from formula_weights import fixed_images, set_formula_weights, write_fixture  # noqa: E402

SIZE = 224
BATCH = 2
FEATURE_SIZE = (15, 27)
CHANNELS = [0, 37, 127]


def authors_dfnet(repo: str):
    sys.path.insert(0, os.path.join(repo, "script", "feature"))
    import dfnet

    untrained = torchvision.models.vgg16
    dfnet.models.vgg16 = lambda pretrained=False, **k: untrained(weights=None)
    return dfnet.DFNet()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repo", required=True, help="a checkout of ActiveVisionLab/DFNet")
    args = ap.parse_args()
    torch.set_num_threads(2)
    model = authors_dfnet(os.path.abspath(args.repo))
    keys = set_formula_weights(model)
    model.eval()
    # The authors' forward normalises [0, 1] images with ImageNet's mean and deviation.
    images = fixed_images(BATCH, SIZE) * 0.5 + 0.5
    with torch.no_grad():
        features, pose = model(images, return_feature=True, isSingleStream=True,
                               upsampleH=FEATURE_SIZE[0], upsampleW=FEATURE_SIZE[1])
    stack = features[0]  # [3, B, C, H, W]
    rnd = lambda t: [round(float(v), 8) for v in t.flatten()]
    maps = []
    for level in range(stack.shape[0]):
        f = stack[level]
        maps.append({
            "channels": {str(c): rnd(f[:, c]) for c in CHANNELS},
            "channel_means": rnd(f.mean(dim=(2, 3))),
        })
    out = {
        "source": "ActiveVisionLab/DFNet script/feature/dfnet.py (DFNet), torchvision VGG-16",
        "torch": torch.__version__,
        "image_size": SIZE,
        "input": "fixed_images * 0.5 + 0.5, in [0, 1]",
        "feature_size": list(FEATURE_SIZE),
        "keys": keys,
        "pose": [rnd(row) for row in pose],
        "maps": maps,
    }
    print(f"{len(keys)} tensors, pose[0] {pose[0].tolist()}", file=sys.stderr)
    print("feature std per level", [float(stack[i].std()) for i in range(3)], file=sys.stderr)
    write_fixture("dfnet_reference.json", out)

if __name__ == "__main__":
    main()
