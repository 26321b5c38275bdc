"""Every pose format through Python: round trips, conventions and the map-free confidence."""

import zipfile

import numpy as np
import pytest

import hrapr


def random_poses(n, rng, names):
    pos = rng.uniform(-3, 3, size=(n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return names, pos, q


def same_rotations(q1, q2):
    """q and −q are one rotation: align the signs, then compare."""
    sign = np.sign((q1 * q2).sum(axis=1, keepdims=True))
    np.testing.assert_allclose(q1 * sign, q2, atol=1e-9)


@pytest.mark.parametrize("fmt", ["hrapr", "cambridge", "submission", "nefes", "dsac", "kapture"])
def test_round_trip(tmp_path, fmt):
    rng = np.random.default_rng(3)
    names = [f"seq-0{i % 3 + 1}/frame-{i:06d}.color.png" for i in range(20)]
    names, pos, q = random_poses(20, rng, names)
    out = tmp_path / ("poses" if fmt in ("dsac", "kapture") else "poses.txt")
    camera = {"image_size": (640, 480)} if fmt == "kapture" else {}
    hrapr.write_poses(out, names, pos, q, format=fmt, **camera)
    back_names, back_pos, back_q = hrapr.read_poses(out, format=fmt)
    index = {n: i for i, n in enumerate(back_names)}
    key = (lambda n: n.replace("/", "-").removesuffix(".color.png")) if fmt == "dsac" else (lambda n: n)
    order = [index[key(n)] for n in names]
    np.testing.assert_allclose(back_pos[order], pos, atol=1e-9)
    same_rotations(back_q[order], q)


def test_mapfree_zip_follows_the_benchmark(tmp_path):
    rng = np.random.default_rng(4)
    names = [f"s{k:05d}/seq1/frame_{i:05d}.jpg" for k in range(3) for i in range(0, 50, 5)]
    names, pos, q = random_poses(len(names), rng, names)
    s = rng.uniform(0, 1, size=len(names)).astype(np.float32)
    z = tmp_path / "submission.zip"
    hrapr.write_poses(z, names, pos, q, format="mapfree", confidence=s)
    with zipfile.ZipFile(z) as f:
        members = sorted(f.namelist())
        assert members == ["pose_s00000.txt", "pose_s00001.txt", "pose_s00002.txt"]
        # The benchmark's reader: single spaces, 9 fields, world-to-camera, frame at [-9:-4].
        line = f.read("pose_s00001.txt").decode().splitlines()[0].split(" ")
    assert len(line) == 9 and int(line[0][-9:-4]) == 0
    qw, qx, qy, qz, tx, ty, tz = map(float, line[1:8])
    i = names.index("s00001/" + line[0])
    # t = −R_wc c, with R_wc the inverse of the camera-to-world rotation.
    w, x, y, zz = q[i]
    r_cw = np.array([[1 - 2 * (y * y + zz * zz), 2 * (x * y - zz * w), 2 * (x * zz + y * w)],
                     [2 * (x * y + zz * w), 1 - 2 * (x * x + zz * zz), 2 * (y * zz - x * w)],
                     [2 * (x * zz - y * w), 2 * (y * zz + x * w), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose([tx, ty, tz], -r_cw.T @ pos[i], atol=1e-9)
    got_names, conf = hrapr.read_confidence(z, "mapfree")
    by_name = dict(zip(got_names, conf))
    np.testing.assert_array_equal([by_name[n] for n in names], s.astype(np.float64))
    back_names, back_pos, _ = hrapr.read_poses(z, format="mapfree")
    np.testing.assert_allclose(back_pos[[back_names.index(n) for n in names]], pos, atol=1e-9)


def test_format_errors(tmp_path):
    names, pos, q = ["a/seq1/frame_00000.jpg"], np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]])
    with pytest.raises(hrapr.HraprError, match="needs a confidence"):
        hrapr.write_poses(tmp_path / "x.zip", names, pos, q, format="mapfree")
    with pytest.raises(hrapr.HraprError, match="non-negative"):
        hrapr.write_poses(tmp_path / "x.zip", names, pos, q, format="mapfree", confidence=np.array([-1.0]))
    with pytest.raises(hrapr.HraprError, match="input format only"):
        hrapr.write_poses(tmp_path / "x.txt", names, pos, q, format="ace")
    with pytest.raises(ValueError, match="format: unknown pose format `colmap`"):
        hrapr.read_poses(tmp_path / "x.txt", format="colmap")
    with pytest.raises(ValueError, match="has no confidence column"):
        hrapr.read_confidence(tmp_path / "x.txt", "nefes")
    with pytest.raises(ValueError, match=r"poses: duplicate name `a` \(rows 0 and 1\)"):
        hrapr.write_poses(tmp_path / "x.txt", ["a", "a"], np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)))
    assert not (tmp_path / "x.zip").exists() and not (tmp_path / "x.txt").exists()
    assert "mapfree" in hrapr.formats() and "kapture" in hrapr.formats()
