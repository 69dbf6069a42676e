"""AprilTag pose from synthetic rendered images of the trailer's tag (paper camera: 2880 x 1860, 58.4 deg).

Stated tolerances (tag 0.5 m, image noise sigma 2 grey levels, 0.8 px blur), CG ranges from the tag:

- camera only, 8-12 m: |dx|, |dy| <= 0.25 m, |dpsi| <= 1.5 deg;
- heading-aided (INS heading with 0.3 deg error), 8-30 m: |dx|, |dy| <= 0.35 m.

A small tag's orientation is weakly observable from afar (the two IPPE solutions differ by a yaw), which is
why the heading-aided fix is the one :mod:`hardware.drive` uses.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hardware.apriltag import Mounting, boat_pose, detect_tags, paper_camera, render_tag_image

CAM = paper_camera()
MOUNT = Mounting()

# (x, y, psi) of the CG; every tag is well inside the field of view.
CLOSE = [(-8.0, 0.0, 0.0), (-9.0, 0.6, 0.08), (-10.0, -0.8, -0.05), (-12.0, 1.2, 0.1)]
FAR = [(-15.0, -1.5, 0.1), (-20.0, 2.0, -0.08), (-25.0, -2.0, 0.05), (-30.0, 3.0, 0.1)]


def _errors(pose, heading_error: float | None = None) -> tuple[float, float, float]:
    img = render_tag_image(CAM, MOUNT, pose, seed=int(-pose[0]))
    dets = detect_tags(img, CAM, MOUNT.tag_size)
    assert [d.tag_id for d in dets] == [MOUNT.tag_id], f"tag not found at {pose}"
    heading = None if heading_error is None else pose[2] + heading_error
    x, y, psi = boat_pose(dets[0], MOUNT, heading=heading)
    return x - pose[0], y - pose[1], math.degrees(math.atan2(math.sin(psi - pose[2]), math.cos(psi - pose[2])))


@pytest.mark.parametrize("pose", CLOSE)
def test_camera_only_pose_close_in(pose) -> None:
    dx, dy, dpsi = _errors(pose)
    print(f"camera only {pose}: dx {dx:+.3f} m, dy {dy:+.3f} m, dpsi {dpsi:+.2f} deg")
    assert abs(dx) <= 0.25 and abs(dy) <= 0.25 and abs(dpsi) <= 1.5


@pytest.mark.parametrize("pose", CLOSE[::2] + FAR)
def test_heading_aided_position(pose) -> None:
    err = math.radians(0.3) * (1 if pose[1] >= 0 else -1)
    dx, dy, _ = _errors(pose, heading_error=err)
    print(f"heading-aided {pose}: dx {dx:+.3f} m, dy {dy:+.3f} m")
    assert abs(dx) <= 0.35 and abs(dy) <= 0.35


def test_no_tag_no_detection_and_wrong_family_ignored() -> None:
    import cv2

    blank = np.full((CAM.height, CAM.width), 140, np.uint8)
    assert detect_tags(blank, CAM, 0.5) == []
    other = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), 3, 200)
    blank[800:1000, 1300:1500] = other
    assert detect_tags(blank, CAM, 0.5) == []
