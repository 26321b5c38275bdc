"""Pose regressors exported from PyTorch as users export them, and onnxruntime's outputs on them.

Real architectures at small widths (random weights, batch-norm statistics randomised so that
they matter): torchvision's MobileNetV3-small (width 0.25: depthwise convolutions, squeeze-and-
excitation, hard-swish) and a Vision Transformer (2 layers, patch 16: attention, layer norm,
GELU), each under a pose head (embedding → position [batch, 3], rotation [batch, 4] w x y z).
Exported by `torch.onnx.export`, weights in external data (`<model>.onnx.data`):

  mnv3_fixed         torch's current exporter (dynamo), batch fixed at 2
  mnv3_dynamic       dynamo, `dynamic_axes={"image": {0: "batch"}, ...}`
  mnv3_dynamic_hw    dynamo, batch, height and width symbolic
  mnv3_legacy        the TorchScript exporter (`dynamo=False`) with `dynamic_axes`
  vit_dynamic        dynamo, batch symbolic

Writes crates/hrapr-onnx/tests/fixtures/torch/: the models, img{0,1,2}.png (48 × 48) and
reference.json (onnxruntime's outputs per image, ImageNet normalisation).

    pip install torch torchvision onnx onnxscript onnxruntime pillow
    python3 scripts/onnx_torch_exports.py
"""

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from PIL import Image
from torch import nn
from torchvision.models import mobilenet_v3_small
from torchvision.models.vision_transformer import VisionTransformer

OUT = Path(__file__).resolve().parents[1] / "crates" / "hrapr-onnx" / "tests" / "fixtures" / "torch"
SIZE = 48
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)
OUTPUTS = ["position", "rotation", "embedding"]


class PoseRegressor(nn.Module):
    """A backbone's embedding under PoseNet-style position and rotation heads."""

    def __init__(self, backbone, dim):
        super().__init__()
        self.backbone = backbone
        self.position = nn.Linear(dim, 3)
        self.rotation = nn.Linear(dim, 4)

    def forward(self, image):
        e = self.backbone(image)
        return self.position(e), self.rotation(e), e


def mobilenet():
    net = mobilenet_v3_small(width_mult=0.25)
    backbone = nn.Sequential(net.features, nn.AdaptiveAvgPool2d(1), nn.Flatten(1))
    dim = net.features[-1].out_channels
    return PoseRegressor(backbone, dim)


def vit():
    net = VisionTransformer(
        image_size=SIZE, patch_size=16, num_layers=2, num_heads=2, hidden_dim=32, mlp_dim=64
    )
    net.heads = nn.Identity()
    return PoseRegressor(net, 32)


def randomise_batch_norm(model, gen):
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.copy_(0.2 * torch.randn(m.running_mean.shape, generator=gen))
            m.running_var.copy_(torch.rand(m.running_var.shape, generator=gen) + 0.5)
            m.weight.data.copy_(1 + 0.2 * torch.randn(m.weight.shape, generator=gen))
            m.bias.data.copy_(0.1 * torch.randn(m.bias.shape, generator=gen))


def export(model, name, batch, dynamic, dynamo=True):
    x = torch.zeros(batch, 3, SIZE, SIZE)
    axes = None
    if dynamic:
        first = {0: "batch"} if dynamic == "batch" else {0: "batch", 2: "height", 3: "width"}
        axes = {"image": first, **{o: {0: "batch"} for o in OUTPUTS}}
    path = OUT / f"{name}.onnx"
    for old in (path, OUT / f"{name}.onnx.data"):
        old.unlink(missing_ok=True)
    kwargs = dict(external_data=True) if dynamo else {}
    torch.onnx.export(
        model, (x,), str(path), input_names=["image"], output_names=OUTPUTS,
        dynamic_axes=axes, opset_version=18 if dynamo else 17, dynamo=dynamo, **kwargs,
    )
    # Each node's metadata (dynamo's stack traces: 270 kB a model) is dropped to keep the
    # fixtures small; the graph, its value_info and the weights stay as exported. The weights go
    # to external data for the TorchScript exporter too, which keeps small models whole.
    m = onnx.load(str(path))
    for node in m.graph.node:
        del node.metadata_props[:]
        node.doc_string = ""
    (OUT / f"{name}.onnx.data").unlink(missing_ok=True)
    onnx.save(m, str(path), save_as_external_data=True, location=f"{name}.onnx.data",
              size_threshold=1024)
    return path


def images(rng):
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    out = []
    for i in range(3):
        phase = rng.uniform(0, 6.28, size=3)
        img = np.stack([127 + 120 * np.sin(0.25 * (i + 1) * xx + 0.2 * yy + p) for p in phase], axis=2)
        img = np.clip(img + rng.normal(scale=8, size=img.shape), 0, 255).astype(np.uint8)
        Image.fromarray(img).save(OUT / f"img{i}.png")
        out.append(img)
    x = (np.stack(out).astype(np.float32) / 255.0 - MEAN) / STD
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2))


def per_image(path, x, batch):
    """onnxruntime's outputs image by image, run `batch` images at a time (the last batch
    padded with the first image, when the graph's batch is fixed)."""
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    rows = {o: [] for o in OUTPUTS}
    for start in range(0, len(x), batch):
        chunk = x[start:start + batch]
        pad = batch - len(chunk)
        feed = np.concatenate([chunk, np.repeat(x[:1], pad, axis=0)]) if pad else chunk
        for o, v in zip(OUTPUTS, session.run(OUTPUTS, {"image": feed})):
            rows[o].extend(v[: len(chunk)].tolist())
    return rows


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1)
    x = images(np.random.default_rng(0))
    mnv3 = mobilenet().eval()
    randomise_batch_norm(mnv3, gen)
    tiny_vit = vit().eval()
    exports = {
        "mnv3_fixed": (mnv3, 2, None, True),
        "mnv3_dynamic": (mnv3, 2, "batch", True),
        "mnv3_dynamic_hw": (mnv3, 2, "batch+hw", True),
        "mnv3_legacy": (mnv3, 2, "batch", False),
        "vit_dynamic": (tiny_vit, 2, "batch", True),
    }
    reference = {"images": [f"img{i}.png" for i in range(3)], "size": SIZE, "models": {}}
    with torch.no_grad():
        for name, (model, batch, dynamic, dynamo) in exports.items():
            path = export(model, name, batch, dynamic, dynamo)
            rows = per_image(path, x, batch if dynamic is None else 3)
            torch_out = model(torch.from_numpy(x if dynamic else x[:batch]))
            for o, t in zip(OUTPUTS, torch_out):
                ours = np.array(rows[o][: len(t)])
                assert np.abs(ours - t.numpy()).max() < 1e-4, (name, o)
            reference["models"][name] = {
                "batch": batch if dynamic is None else None,
                "dynamic": dynamic,
                "exporter": "dynamo" if dynamo else "torchscript",
                **rows,
            }
    reference["torch"] = torch.__version__
    reference["onnxruntime"] = ort.__version__
    (OUT / "reference.json").write_text(json.dumps(reference, indent=1))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
