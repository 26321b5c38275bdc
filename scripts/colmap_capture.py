#!/usr/bin/env python3
"""A COLMAP reconstruction of a real capture for hrapr, made with pycolmap (pip), two ways:

- `joint/`: every image reconstructed together (SIFT, exhaustive matching, one camera);
- `registered/`: the training images reconstructed alone, then the test images registered
  into that model with the training images' poses held fixed, so that no test observation
  shaped the training poses the map is built on.

Each is a COLMAP layout hrapr reads (`images/` + `sparse/0`, text). The split is hrapr's
holdout (`--holdout-every N`: every N-th image in name order, from the first, is a test image).
The photos are read from IMAGES and written downscaled to at most --max-size pixels.

Used for openMVG's Sceaux Castle sample (11 photos of a facade, © 2012 Pierre Moulon,
distributed with openMVG as its sample data; the photos stay out of this repository):

    git clone https://github.com/openMVG/ImageDataset_SceauxCastle /tmp/sceaux-src
    python3 scripts/colmap_capture.py /tmp/sceaux-src/images /tmp/sceaux --holdout-every 4
    hrapr map build --dataset /tmp/sceaux/registered --holdout-every 4 --out /tmp/sceaux/registered.map

and for Strecha et al.'s Herz-Jesu-P25 (25 photos along a church facade, 3072 × 2048, with
LIDAR-registered metric cameras; "On Benchmarking Camera Calibration and Multi-View Stereo for
High Resolution Imagery", CVPR 2008, EPFL CVLab's multi-view data, free for research use, as
openMVG's SfM_quality_evaluation repository re-hosts it). `--gt-cameras` reads the benchmark's
`.camera` files and prints COLMAP's metres per unit (the median ratio of camera distances), the
value for hrapr's `--metres-per-unit`:

    git clone https://github.com/openMVG/SfM_quality_evaluation /tmp/strecha
    H=/tmp/strecha/Benchmarking_Camera_Calibration_2008/Herz-Jesus-P25
    python3 scripts/colmap_capture.py $H/images /tmp/herzjesu --holdout-every 4 --gt-cameras $H/gt_dense_cameras
"""

import argparse
import pathlib
import shutil

import cv2
import numpy as np
import pycolmap


def resized(src, dst, max_size):
    dst.mkdir(parents=True, exist_ok=True)
    names = []
    for p in sorted(src.iterdir()):
        if p.suffix.lower() not in {".jpg", ".jpeg", ".png"}:
            continue
        img = cv2.imread(str(p))
        s = max_size / max(img.shape[:2])
        if s < 1:
            img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        name = p.stem + ".jpg"
        cv2.imwrite(str(dst / name), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        names.append(name)
    return names


def database(images, names, path):
    if path.exists():
        path.unlink()
    opts = pycolmap.FeatureExtractionOptions()
    opts.sift.max_num_features = 8192
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_RADIAL"
    pycolmap.extract_features(path, images, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=opts)
    pycolmap.match_exhaustive(path)


def largest(models):
    return max(models.values(), key=lambda r: r.num_reg_images())


def write_layout(rec, images, out):
    sparse = out / "sparse" / "0"
    sparse.mkdir(parents=True, exist_ok=True)
    rec.write_text(str(sparse))
    if (out / "images").exists():
        shutil.rmtree(out / "images")
    shutil.copytree(images, out / "images")
    print(f"{out}: {rec.num_reg_images()} images registered, {rec.num_points3D()} points")


def metres_per_unit(rec, gt_dir):
    """The median ratio of metric (Strecha `.camera` files: K, distortion, R, centre) to model
    camera distances over every pair of images both hold."""
    gt = {}
    for f in sorted(gt_dir.glob("*.camera")):
        v = np.array(f.read_text().split(), float)
        gt[f.name[: -len(".camera")]] = v[21:24]
    model = {}
    for img in rec.images.values():
        pose = img.cam_from_world() if callable(img.cam_from_world) else img.cam_from_world
        model[img.name] = -pose.rotation.matrix().T @ pose.translation
    names = sorted(set(gt) & set(model))
    a = np.array([gt[n] for n in names])
    b = np.array([model[n] for n in names])
    da = np.linalg.norm(a[:, None] - a[None], axis=2)
    db = np.linalg.norm(b[:, None] - b[None], axis=2)
    ratio = da[db > 0] / db[db > 0]
    return float(np.median(ratio)), np.percentile(ratio, [5, 95])


def main():
    a = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    a.add_argument("images", type=pathlib.Path)
    a.add_argument("out", type=pathlib.Path)
    a.add_argument("--holdout-every", type=int, default=8)
    a.add_argument("--max-size", type=int, default=1600)
    a.add_argument("--gt-cameras", type=pathlib.Path,
                   help="a folder of metric Strecha .camera files: print the model's metres per unit")
    args = a.parse_args()
    work = args.out / "work"
    images = work / "images"
    names = resized(args.images, images, args.max_size)
    test = set(names[:: args.holdout_every])
    train = [n for n in names if n not in test]
    db = work / "database.db"
    if not db.exists():
        database(images, names, db)

    opts = pycolmap.IncrementalPipelineOptions()
    opts.random_seed = 0
    joint = largest(pycolmap.incremental_mapping(db, images, work / "joint", opts))
    write_layout(joint, images, args.out / "joint")

    opts.image_names = train
    alone = largest(pycolmap.incremental_mapping(db, images, work / "train", opts))
    (work / "train_model").mkdir(parents=True, exist_ok=True)
    alone.write(str(work / "train_model"))
    reg_opts = pycolmap.IncrementalPipelineOptions()
    reg_opts.random_seed = 0
    reg_opts.fix_existing_frames = True
    reg = largest(pycolmap.incremental_mapping(db, images, work / "registered", reg_opts,
                                               input_path=work / "train_model"))
    missing = [n for n in names if reg.find_image_with_name(n) is None]
    if missing:
        print(f"not registered: {missing}")
    write_layout(reg, images, args.out / "registered")
    if args.gt_cameras:
        for label, rec in [("joint", joint), ("registered", reg)]:
            s, (lo, hi) = metres_per_unit(rec, args.gt_cameras)
            print(f"{label}: --metres-per-unit {s:.4f} (5-95 % of the pairs: {lo:.4f}-{hi:.4f})")


if __name__ == "__main__":
    main()
