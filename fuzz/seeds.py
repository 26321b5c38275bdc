"""Seed corpora for the fuzz targets: one or a few valid inputs per reader, written with the
reference tools (numpy, zipfile, Pillow, the hrapr Python package) or by hand as each format's
documentation lays it out. libFuzzer grows the corpus from these (`fuzz/run.sh`).

    python3 fuzz/seeds.py
"""

import io
import json
import shutil
import struct
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
SEP = b"\n--8<--\n"

POSE = "seq-01/frame-000000.color.png 0.1 -0.2 1.5 0.9 0.1 -0.3 0.3\nseq-01/frame-000001.color.png 0 0 0 1 0 0 0\n"
W2C = "seq-01/frame-000000.color.png 0.9 0.1 -0.3 0.3 0.1 -0.2 1.5\n"


def seeds():
    s = {}
    s["pose_file"] = [POSE.encode()]
    s["similarity"] = [b"seq-01/frame-000000.color.png 0.93\nseq-01/frame-000001.color.png 0\n"]
    s["similarity_details"] = [
        b"name,score,neighbours,best_match\n"
        b"seq-01/frame-000000.color.png,0.93,4,seq-02/frame-000010.color.png\nseq-01/b.png,0,0,\n"
    ]
    s["cambridge"] = [
        b"Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"
        b"seq1/frame00001.png 1.0 2.0 3.0 0.9 0.1 -0.3 0.3\n"
    ]
    s["sfm_pgt"] = [b"seq-01/frame-000000.color.png 0.9 0.1 -0.3 0.3 0.1 -0.2 1.5 525.0\n"]
    s["submission"] = [W2C.encode()]
    s["nefes"] = [b"seq-01/frame-000000.color.png 1 0 0 0.5 0 1 0 -0.5 0 0 1 2\n"]
    s["ace"] = [b"seq-01/frame-000000.color.png 0.9 0.1 -0.3 0.3 0.1 -0.2 1.5 1.2 0.03 812\n"]
    s["seven_scenes_pose"] = [b"1 0 0 0.5\n0 1 0 -0.5\n0 0 1 2\n0 0 0 1\n"]
    s["dsac"] = [b"1 0 0 0.5\n0 1 0 -0.5\n0 0 1 2\n0 0 0 1\n" + SEP + b"0 -1 0 0\n1 0 0 0\n0 0 1 0\n0 0 0 1\n"]
    s["nvm"] = [
        b"NVM_V3\n\n2\nseq1/frame00001.jpg 1671.3 0.9 0.1 -0.3 0.3 1 2 3 0.01 0\n"
        b"seq1/frame00002.jpg 1670.0 1 0 0 0 0 0 0 0 0\n0\n"
    ]
    s["transforms"] = [
        json.dumps({
            "fl_x": 500, "fl_y": 500, "cx": 320, "cy": 240, "w": 640, "h": 480, "k1": -0.1,
            "frames": [{"file_path": "images/0001.jpg", "transform_matrix": np.eye(4).tolist()}],
        }).encode(),
        json.dumps({
            "camera_angle_x": 0.69,
            "frames": [{"file_path": "./train/r_0", "transform_matrix": np.eye(4).tolist(),
                        "w": 800, "h": 800}],
        }).encode(),
    ]
    s["kapture"] = [
        b"# kapture format: 1.1\ncam0, phone, camera, OPENCV, 640, 480, 500, 505, 320, 240, -0.1, 0.02, 0.001, 0\n"
        + SEP + b"# kapture format: 1.1\n0, cam0, a.jpg\n1, cam1, b.jpg\n"
        + SEP + b"# kapture format: 1.1\n0, cam0, 0.9, 0.1, -0.3, 0.3, 0.1, -0.2, 1.5\n1, rig, 1, 0, 0, 0, 0, 0, 0\n"
        + SEP + b"# kapture format: 1.1\nrig, cam1, 1, 0, 0, 0, 0.1, 0, 0\nrig, cam0, , , , , , , \n"
    ]
    s["colmap_text"] = [
        b"# Camera list\n1 OPENCV 640 480 500 505 320 240 -0.1 0.02 0.001 0\n2 SIMPLE_PINHOLE 320 240 260 160 120\n"
        + SEP + b"# Image list\n1 0.9 0.1 -0.3 0.3 0.1 -0.2 1.5 1 IMG 0001.jpg\n\n2 1 0 0 0 0 0 0 2 b.jpg\n3.5 4.5 -1\n"
    ]
    cam = struct.pack("<QiiQQ", 1, 1, 4, 640, 480) + struct.pack("<8d", 500, 505, 320, 240, -0.1, 0.02, 0.001, 0)
    img = struct.pack("<Qi7di", 1, 1, 0.9, 0.1, -0.3, 0.3, 0.1, -0.2, 1.5, 1) + b"a.jpg\0" + struct.pack("<Q2dq", 1, 3.5, 4.5, 42)
    s["colmap_binary"] = [cam + SEP + img]
    zbuf = io.BytesIO()
    with zipfile.ZipFile(zbuf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("pose_s00000.txt", "# comment\nseq1/frame_00000.jpg 0.9 0.1 -0.3 0.3 0.1 -0.2 1.5 0.8\n")
        z.writestr("pose_s00001.txt", "seq1/frame_00005.jpg 1 0 0 0 0 0 0 0\n")
    s["mapfree"] = [zbuf.getvalue()]
    npys = []
    for a in [np.arange(12, dtype=np.float32).reshape(3, 4), np.ones(5, np.float64), np.zeros((2, 3), np.float32, order="F")]:
        b = io.BytesIO()
        np.save(b, a)
        npys.append(b.getvalue())
    s["npy"] = npys
    s["stage_record"] = [json.dumps({
        "stage": "train", "hrapr_version": "0.1.0", "settings": {"epochs": 3, "out": "model"},
        "inputs": {"the dataset": {"size": 10, "crc32": "00000000"}},
    }, indent=1).encode()]
    try:
        from PIL import Image

        imgs = []
        for fmt in ["PNG", "JPEG", "BMP"]:
            b = io.BytesIO()
            Image.fromarray((np.arange(8 * 6 * 3) % 256).astype(np.uint8).reshape(6, 8, 3)).save(b, fmt)
            imgs.append(b.getvalue())
        b = io.BytesIO()
        Image.fromarray(np.arange(48, dtype=np.uint16).reshape(6, 8)).save(b, "PNG")
        imgs.append(b.getvalue())
        s["image"] = imgs
    except ImportError:
        pass
    try:
        import hrapr

        rng = np.random.default_rng(0)
        q = rng.normal(size=(4, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        db = hrapr.FeatureDb.build(rng.normal(size=(4, 3)), q, rng.normal(size=(4, 8)).astype(np.float32))
        tmp = ROOT / "db.tmp"
        db.save(tmp)
        s["database"] = [tmp.read_bytes()]
        tmp.unlink()
    except ImportError:
        pass
    s["map"] = [map_file()]
    onnx = ROOT.parent / "crates" / "hrapr-onnx" / "tests" / "fixtures"
    s["onnx"] = [(onnx / "tiny_apr.onnx").read_bytes(), (onnx / "bad_rank.onnx").read_bytes()]
    return s


def map_file():
    """A two-image map (`hrapr_io::map`) laid out by hand: safetensors with a CRC-32 over the
    header JSON and every tensor's bytes, in name order."""
    import zlib

    header = {
        "names": ["seq-01/frame-000000.color.png", "seq-01/frame-000001.color.png"],
        "dim": 4,
        "intrinsics": {"width": 64, "height": 48, "fx": 58.5, "fy": 58.5, "cx": 32.0, "cy": 24.0},
        "descriptor": "rootsift-u8",
        "descriptor_scale": 512.0,
        "source": "depth",
        "settings": {},
    }
    tensors = {
        "descriptors": ("U8", [3, 4], bytes(range(12))),
        "keypoints": ("F32", [3, 2], struct.pack("<6f", 1.5, 2.5, 3.5, 4.5, 10.5, 20.5)),
        "offsets": ("U64", [3], struct.pack("<3Q", 0, 2, 3)),
        "points": ("F64", [3, 3], struct.pack("<9d", 0, 0, 2, 0.1, 0, 2, 0, 0.2, 3)),
        "poses": ("F64", [2, 7], struct.pack("<14d", 0, 0, 0, 1, 0, 0, 0, 0.1, 0, 0, 1, 0, 0, 0)),
    }
    text = json.dumps(header, separators=(",", ":"))
    crc = zlib.crc32(text.encode())
    head, data = {}, b""
    for name, (dtype, shape, raw) in tensors.items():
        crc = zlib.crc32(raw, crc)
        head[name] = {"dtype": dtype, "shape": shape, "data_offsets": [len(data), len(data) + len(raw)]}
        data += raw
    head["__metadata__"] = {"format": "hrapr-map", "format_version": "1", "header": text, "crc32": f"{crc:08x}"}
    h = json.dumps(head).encode()
    h += b" " * (-len(h) % 8)
    return struct.pack("<Q", len(h)) + h + data


def main():
    for target, items in seeds().items():
        d = ROOT / "seeds" / target
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir(parents=True)
        for i, data in enumerate(items):
            (d / f"seed{i}").write_bytes(data)
    print(f"wrote {ROOT / 'seeds'}")


if __name__ == "__main__":
    main()
