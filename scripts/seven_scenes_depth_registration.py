#!/usr/bin/env python3
"""How far 7-Scenes' raw depth is from being registered to its colour images.

7-Scenes ships each frame's depth as the Kinect's depth camera saw it (f 585 px at 640×480) and
its pose as the depth camera's; the colour camera has f 525 px and sits ~2.6 cm and ~0.7° from
it (kapture's `rigs.txt`). Using the depth map as if it were the colour image's puts each depth
pixel (u, v) at the colour pixel (u, v). This script back-projects every valid depth pixel with
the depth camera, moves it into the colour camera and projects it there, and prints how far that
lands from (u, v): the error of treating the raw depth as registered.

    python3 scripts/seven_scenes_depth_registration.py ../shared/data/real/7scenes-stairs
"""

import pathlib
import sys

import cv2
import numpy as np

# kapture's 7-Scenes rig: the colour camera from the depth camera (rig-to-sensor, qw qx qy qz, t).
Q = np.array([-0.9999829690719851, -0.004080640735846227, 0.00394659107519435, 0.0013543840101732576])
T = np.array([-0.025558943178152542, 0.00010109636268061706, 0.002031832172948704])


def rotation(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def main():
    root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/real/7scenes-stairs")
    r = rotation(Q)
    errors = []
    for depth_png in sorted((root / "7scenes").glob("seq-*/frame-*.depth.png")):
        d = cv2.imread(str(depth_png), cv2.IMREAD_UNCHANGED).astype(np.float64)
        h, w = d.shape
        v, u = np.nonzero((d > 0) & (d < 65535))
        z = d[v, u] / 1000.0
        # Pixel centres at half-integers; principal point at the image centre.
        x = (u + 0.5 - w / 2) / 585.0 * z
        y = (v + 0.5 - h / 2) / 585.0 * z
        p = r @ np.stack([x, y, z]) + T[:, None]
        uc = 525.0 * p[0] / p[2] + w / 2 - 0.5
        vc = 525.0 * p[1] / p[2] + h / 2 - 0.5
        errors.append(np.hypot(uc - u, vc - v))
    e = np.concatenate(errors)
    print(f"{len(errors)} frames, {e.size} depth pixels: colour pixel vs the raw depth pixel "
          f"median {np.median(e):.1f} px, 90 % {np.percentile(e, 90):.1f} px, max {e.max():.1f} px")


if __name__ == "__main__":
    main()
