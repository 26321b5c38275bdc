"""hrapr's kapture against the official `kapture` package (NAVER LABS): each reads what the other
writes, cameras and rigs included."""

import numpy as np
import pytest

import hrapr

kapture = pytest.importorskip("kapture")
from kapture.io.csv import kapture_from_dir, kapture_to_dir  # noqa: E402



def random_poses(n, rng):
    pos = rng.uniform(-3, 3, size=(n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return pos, q


def same_rotations(q1, q2):
    """q and −q are one rotation."""
    np.testing.assert_allclose(np.abs((q1 * q2).sum(axis=1)), 1.0, atol=1e-9)


def camera_to_world(pose_transform):
    """A kapture world-to-camera PoseTransform as (centre, wxyz quaternion) camera-to-world."""
    inv = pose_transform.inverse()
    return np.asarray(inv.t_raw, dtype=float), np.asarray(inv.r_raw, dtype=float)


def kapture_poses(k, names):
    """Each image's camera-to-world pose as the package computes it (through rigs)."""
    by_name = {}
    for ts, sensor, name in kapture.flatten(k.records_camera):
        if (ts, sensor) in k.trajectories:
            by_name[name] = k.trajectories[ts, sensor]
        else:
            for rig, members in k.rigs.items():
                if sensor in members and (ts, rig) in k.trajectories:
                    by_name[name] = kapture.PoseTransform.compose(
                        [members[sensor], k.trajectories[ts, rig]]
                    )
    pos, q = zip(*(camera_to_world(by_name[n]) for n in names))
    return np.array(pos), np.array(q)


@pytest.mark.parametrize(
    "camera, model, params",
    [
        ({"image_size": (640, 480)}, "UNKNOWN_CAMERA", [640, 480]),
        (
            {"image_size": (640, 480), "intrinsics": (525.0, 525.0, 320.0, 240.0)},
            "SIMPLE_PINHOLE",
            [640, 480, 525, 320, 240],
        ),
        (
            {"image_size": (1920, 1080), "intrinsics": (1500.0, 1510.0, 959.5, 540.5)},
            "PINHOLE",
            [1920, 1080, 1500, 1510, 959.5, 540.5],
        ),
    ],
)
def test_the_package_loads_what_hrapr_writes(tmp_path, camera, model, params):
    rng = np.random.default_rng(11)
    names = [f"query/seq-0{i % 2 + 1}/frame-{i:06d}.color.png" for i in range(12)]
    pos, q = random_poses(12, rng)
    out = tmp_path / "kapture"
    hrapr.write_poses(out, names, pos, q, format="kapture", **camera)
    k = kapture_from_dir(str(out))
    assert list(k.sensors.keys()) == ["cam0"]
    cam = k.sensors["cam0"]
    assert cam.camera_type.value == model
    np.testing.assert_allclose(cam.camera_params, params)
    kpos, kq = kapture_poses(k, names)
    np.testing.assert_allclose(kpos, pos, atol=1e-9)
    same_rotations(kq, q)


def test_hrapr_reads_a_pinhole_rig_the_package_writes(tmp_path):
    rng = np.random.default_rng(12)
    sensors = kapture.Sensors()
    sensors["left"] = kapture.Camera(kapture.CameraType.PINHOLE, [640, 480, 500, 501, 320, 240])
    sensors["right"] = kapture.Camera(kapture.CameraType.PINHOLE, [640, 480, 500, 501, 321, 239])
    rigs = kapture.Rigs()
    # rig-to-sensor: the right camera 12 cm along the rig's x and slightly turned.
    rigs["stereo", "left"] = kapture.PoseTransform()
    turn = kapture.PoseTransform(r=[np.cos(0.05), 0, np.sin(0.05), 0], t=[-0.12, 0, 0])
    rigs["stereo", "right"] = turn
    records = kapture.RecordsCamera()
    trajectories = kapture.Trajectories()
    names = []
    for ts in range(6):
        qr = rng.normal(size=4)
        qr /= np.linalg.norm(qr)
        trajectories[ts, "stereo"] = kapture.PoseTransform(r=qr, t=rng.uniform(-2, 2, size=3))
        for cam in ("left", "right"):
            name = f"{cam}/{ts:04d}.jpg"
            records[ts, cam] = name
            names.append(name)
    # One camera posed directly, not through the rig.
    records[9, "left"] = "left/0009.jpg"
    trajectories[9, "left"] = kapture.PoseTransform(r=[0, 1, 0, 0], t=[1, 2, 3])
    names.append("left/0009.jpg")
    k = kapture.Kapture(
        sensors=sensors, rigs=rigs, trajectories=trajectories, records_camera=records
    )
    kapture_to_dir(str(tmp_path / "k"), k)
    back_names, back_pos, back_q = hrapr.read_poses(tmp_path / "k", format="kapture")
    assert sorted(back_names) == sorted(names)
    index = {n: i for i, n in enumerate(back_names)}
    order = [index[n] for n in names]
    want_pos, want_q = kapture_poses(kapture_from_dir(str(tmp_path / "k")), names)
    np.testing.assert_allclose(back_pos[order], want_pos, atol=1e-9)
    same_rotations(back_q[order], want_q)


def write_png(path, width, height):
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (width, height), (90, 120, 30)).save(path)


def test_a_dataset_camera_with_distortion_survives_both_ways(tmp_path, hrapr_cli):
    """A kapture dataset the package writes (OPENCV camera, images on disk) → `hrapr convert
    --dataset` → a kapture the package loads with the same camera and poses."""
    rng = np.random.default_rng(13)
    params = [48, 36, 40.0, 41.0, 23.5, 18.0, -0.12, 0.03, 0.001, -0.0005]
    sensors = kapture.Sensors()
    sensors["phone"] = kapture.Camera(kapture.CameraType.OPENCV, params)
    records = kapture.RecordsCamera()
    trajectories = kapture.Trajectories()
    names = [f"seq/{i:05d}.png" for i in range(10)]
    for ts, name in enumerate(names):
        qr = rng.normal(size=4)
        qr /= np.linalg.norm(qr)
        trajectories[ts, "phone"] = kapture.PoseTransform(r=qr, t=rng.uniform(-1, 1, size=3))
        records[ts, "phone"] = name
    src = tmp_path / "dataset"
    kapture_to_dir(
        str(src),
        kapture.Kapture(sensors=sensors, trajectories=trajectories, records_camera=records),
    )
    for name in names:
        write_png(src / "sensors" / "records_data" / name, 48, 36)
    out = tmp_path / "out"
    hrapr_cli(
        "convert", "--from", "kapture", "--input", str(src), "--to", "kapture",
        "--out", str(out), "--dataset", str(src),
    )
    k = kapture_from_dir(str(out))
    (cam,) = k.sensors.values()
    assert cam.camera_type.value == "OPENCV"
    np.testing.assert_allclose(cam.camera_params, params, rtol=1e-12)
    want = kapture_poses(kapture_from_dir(str(src)), names)
    got = kapture_poses(k, names)
    np.testing.assert_allclose(got[0], want[0], atol=1e-9)
    same_rotations(got[1], want[1])
