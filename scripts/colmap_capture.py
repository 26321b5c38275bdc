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
"""

import argparse
import pathlib
import shutil

import cv2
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


def main():
    a = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    a.add_argument("images", type=pathlib.Path)
    a.add_argument("out", type=pathlib.Path)
    a.add_argument("--holdout-every", type=int, default=8)
    a.add_argument("--max-size", type=int, default=1600)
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


if __name__ == "__main__":
    main()
