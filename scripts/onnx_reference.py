"""Reference outputs for hrapr's ONNX path: a small pose regressor built with the `onnx` package
(convolutions, pooling, FC heads; random weights), run by onnxruntime on three PNG images.

Writes crates/hrapr-onnx/tests/fixtures/: tiny_apr.onnx (input `image` [batch, 3, 32, 40];
outputs `position` [batch, 3], `rotation` [batch, 4] (w x y z), `pose12` [batch, 12] (a 3 × 4
camera-to-world matrix, row-major: an orthonormal rotation times a random scale plus noise, as a
regressor outputs it), `embedding` [batch, 16]), bad_rank.onnx (a rank-3 input), img{0,1,2}.png
and reference.json (onnxruntime's outputs for ImageNet normalisation and for unit, pixel / 255).

    pip install onnx onnxruntime pillow numpy && python3 scripts/onnx_reference.py
"""

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper
from PIL import Image

OUT = Path(__file__).resolve().parents[1] / "crates" / "hrapr-onnx" / "tests" / "fixtures"
H, W = 32, 40
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)


def init(name, array):
    return numpy_helper.from_array(array.astype(np.float32), name)


def tiny_apr(rng):
    w = lambda *s: (rng.normal(size=s) / np.sqrt(np.prod(s[1:]))).astype(np.float32)
    inits = [
        init("c1_w", w(8, 3, 3, 3)), init("c1_b", w(8)),
        init("c2_w", w(16, 8, 3, 3)), init("c2_b", w(16)),
        init("fp_w", w(3, 16)), init("fp_b", w(3)),
        init("fr_w", w(4, 16)), init("fr_b", w(4) + np.array([2, 0, 0, 0], np.float32)),
        init("fm_w", 0.05 * w(12, 16)),
        init("fm_b", np.array([0, -1, 0, 0.5, 0, 0, -1, 0.2, 1, 0, 0, -0.3], np.float32)),
    ]
    nodes = [
        helper.make_node("Conv", ["image", "c1_w", "c1_b"], ["c1"], strides=[2, 2], pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["c1"], ["r1"]),
        helper.make_node("Conv", ["r1", "c2_w", "c2_b"], ["c2"], strides=[2, 2], pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["c2"], ["r2"]),
        helper.make_node("GlobalAveragePool", ["r2"], ["gap"]),
        helper.make_node("Flatten", ["gap"], ["embedding"], axis=1),
        helper.make_node("Gemm", ["embedding", "fp_w", "fp_b"], ["position"], transB=1),
        helper.make_node("Gemm", ["embedding", "fr_w", "fr_b"], ["rotation"], transB=1),
        helper.make_node("Gemm", ["embedding", "fm_w", "fm_b"], ["pose12"], transB=1),
    ]
    out = lambda n, d: helper.make_tensor_value_info(n, TensorProto.FLOAT, ["batch", d])
    graph = helper.make_graph(
        nodes, "tiny_apr",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["batch", 3, H, W])],
        [out("position", 3), out("rotation", 4), out("pose12", 12), out("embedding", 16)],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def bad_rank():
    graph = helper.make_graph(
        [helper.make_node("Relu", ["image"], ["position"])], "bad_rank",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, H, W])],
        [helper.make_tensor_value_info("position", TensorProto.FLOAT, [1, H, W])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    return model


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    model = tiny_apr(rng)
    onnx.save(model, OUT / "tiny_apr.onnx")
    onnx.save(bad_rank(), OUT / "bad_rank.onnx")
    images = []
    yy, xx = np.mgrid[0:H, 0:W]
    for i in range(3):
        phase = rng.uniform(0, 6.28, size=3)
        img = np.stack([127 + 120 * np.sin(0.2 * (i + 1) * xx + 0.3 * yy + p) for p in phase], axis=2)
        img = np.clip(img + rng.normal(scale=8, size=img.shape), 0, 255).astype(np.uint8)
        Image.fromarray(img).save(OUT / f"img{i}.png")
        images.append(img)
    pixels = np.stack(images).astype(np.float32) / 255.0  # [N, H, W, 3]
    session = ort.InferenceSession(str(OUT / "tiny_apr.onnx"), providers=["CPUExecutionProvider"])
    names = [o.name for o in session.get_outputs()]
    reference = {"images": [f"img{i}.png" for i in range(3)], "height": H, "width": W}
    for norm, x in [("imagenet", (pixels - MEAN) / STD), ("unit", pixels)]:
        x = np.ascontiguousarray(x.transpose(0, 3, 1, 2))
        outs = session.run(names, {"image": x})
        reference[norm] = {n: o.tolist() for n, o in zip(names, outs)}
    (OUT / "reference.json").write_text(json.dumps(reference, indent=1))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
