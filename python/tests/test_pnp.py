"""`hrapr map solve` (OpenCV's PnP in USAC + Levenberg–Marquardt) against pycolmap's absolute
pose estimator (COLMAP's LO-RANSAC + refinement) on the same correspondences: a camera seeing
a cloud of points, 0.5 px noise on the true matches, 40 % of them replaced by random pixels."""

import json

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def quaternion_wxyz(r):
    w = np.sqrt(max(0.0, 1 + np.trace(r))) / 2
    return np.array([w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w)])


def scene(seed):
    rng = np.random.default_rng(seed)
    w, h, f = 640, 480, 525.0
    r_cw = rotation(rng.normal(size=3), 0.3)  # camera-to-world
    centre = rng.normal(size=3)
    n = 300
    pix = np.column_stack([rng.uniform(0, w, n), rng.uniform(0, h, n)])
    depth = rng.uniform(1.0, 6.0, n)
    rays = np.column_stack([(pix[:, 0] - w / 2) / f, (pix[:, 1] - h / 2) / f, np.ones(n)])
    world = (r_cw @ (rays * depth[:, None]).T).T + centre
    seen = pix + rng.normal(scale=0.5, size=pix.shape)
    outlier = rng.random(n) < 0.4
    seen[outlier] = np.column_stack([rng.uniform(0, w, outlier.sum()), rng.uniform(0, h, outlier.sum())])
    return (w, h, f), r_cw, centre, seen, world, outlier


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_solve_agrees_with_pycolmap(tmp_path, hrapr_cli, seed):
    (w, h, f), r_cw, centre, pix, world, outlier = scene(seed)
    path = tmp_path / "corr.txt"
    lines = [f"{w} {h} {f} {f} {w / 2} {h / 2}"] + [
        " ".join(repr(float(v)) for v in (*p, *x)) for p, x in zip(pix, world)
    ]
    path.write_text("\n".join(lines) + "\n")
    ours = json.loads(hrapr_cli("map", "solve", "--correspondences", str(path)))
    assert ours["found"]

    # COLMAP's pixel convention is hrapr's: pixel centres at half-integers.
    camera = pycolmap.Camera(model="PINHOLE", width=w, height=h, params=[f, f, w / 2, h / 2])
    opts = pycolmap.AbsolutePoseEstimationOptions()
    opts.ransac.max_error = 2.0
    theirs = pycolmap.estimate_and_refine_absolute_pose(pix, world, camera, opts)
    assert theirs is not None
    cam_from_world = theirs["cam_from_world"]
    r_wc = cam_from_world.rotation.matrix()
    c_theirs = -r_wc.T @ cam_from_world.translation

    c_ours = np.array(ours["centre"])
    q_ours = np.array(ours["wxyz"])
    q_theirs = quaternion_wxyz(r_wc.T)
    angle = 2 * np.degrees(np.arccos(min(1.0, abs(float(q_ours @ q_theirs)))))
    # Both refine on nearly the same inliers: the poses agree far below the noise's effect on
    # either (each is ~1 mm / ~0.02° from the truth here).
    assert np.linalg.norm(c_ours - c_theirs) < 1e-3, (c_ours, c_theirs)
    assert angle < 0.01, angle
    truth_err = np.linalg.norm(c_ours - centre)
    assert truth_err < 5e-3, truth_err
    mask = np.asarray(theirs["inlier_mask"], bool)
    ours_mask = np.zeros(len(pix), bool)
    ours_mask[ours["inliers"]] = True
    # The same correspondences pass both 2 px tests, a few borderline ones aside.
    assert (ours_mask != mask).sum() <= 3, ((ours_mask != mask).sum(), mask.sum(), ours_mask.sum())
    assert not ours_mask[outlier].sum() > 0.05 * outlier.sum()
