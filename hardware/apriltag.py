"""AprilTag (36h11) relative pose from the bow camera: OpenCV ``aruco`` detection and ``solvePnP``.

Frames (DESIGN.md section 2 and OpenCV's conventions):

- camera: x right, y down, z along the optical axis (OpenCV);
- tag: origin at the tag centre, x to the right and y up as seen by someone facing the tag, z out of the
  tag toward that viewer (the corner order OpenCV's ``aruco`` reports: top-left, top-right,
  bottom-right, bottom-left);
- body: x forward, y to port, z up, origin at the CG;
- trailer: origin at the docking point, x up the ramp, y left, z up.

:func:`detect_tags` gives each tag's pose in the camera frame; :func:`boat_pose` turns one into the
boat's (x, y, psi) in the trailer frame from the camera's mounting on the boat and the tag's mounting on
the trailer (:class:`Mounting`). A planar tag has two PnP solutions; the one with the lower reprojection
error is kept. From far away both fit almost equally well (here the ambiguity is a yaw of the tag, which
moves the inferred boat sideways by about range x angle): that is why the paper's Kalman filter smooths
the camera heading, and why :mod:`hardware.drive` trusts the camera only within its stated range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["CameraModel", "TagDetection", "Mounting", "detect_tags", "boat_pose", "camera_to_body_rotation",
           "tag_facing_boat_rotation", "render_tag_image", "paper_camera"]

_R_BODY_CAM = np.array([[0.0, 0.0, 1.0],    # camera z (forward) -> body x
                        [-1.0, 0.0, 0.0],   # camera x (right)   -> body -y
                        [0.0, -1.0, 0.0]])  # camera y (down)    -> body -z


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics [px] and OpenCV distortion (k1, k2, p1, p2, k3) of an image of width x height."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=float)


def paper_camera() -> CameraModel:
    """The paper's bow camera (Fig. 6): 2880 x 1860 px, 58.4 deg horizontal FOV, no distortion assumed."""
    w, h = 2880, 1860
    f = (w / 2) / math.tan(math.radians(58.4) / 2)
    return CameraModel(fx=f, fy=f, cx=(w - 1) / 2, cy=(h - 1) / 2, width=w, height=h)


@dataclass(frozen=True)
class TagDetection:
    """One tag: id, pose of the tag in the camera frame (``R_cam_tag``, ``t_cam_tag`` [m]), corner pixels,
    and the RMS reprojection error [px] of the chosen solution."""

    tag_id: int
    R_cam_tag: np.ndarray
    t_cam_tag: np.ndarray
    corners: np.ndarray
    reprojection_px: float


@dataclass(frozen=True)
class Mounting:
    """Where things are: the camera on the boat and the tag on the trailer.

    :ivar camera_position: camera centre in the body frame [m] (x forward of the CG, y port, z up).
    :ivar camera_rotation: ``R_body_cam`` (3x3), default looking straight ahead, level.
    :ivar tag_position: tag centre in the trailer frame [m].
    :ivar tag_rotation: ``R_trailer_tag`` (3x3), default facing the approaching boat (tag z = -x).
    :ivar tag_size: black-square edge length [m].
    :ivar tag_id: the id to use (36h11).
    """

    camera_position: tuple[float, float, float] = (4.18, 0.0, 1.0)
    camera_rotation: tuple[tuple[float, ...], ...] = tuple(map(tuple, _R_BODY_CAM))
    tag_position: tuple[float, float, float] = (0.0, 0.0, 1.0)
    tag_rotation: tuple[tuple[float, ...], ...] = ((0.0, 0.0, -1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    tag_size: float = 0.5
    tag_id: int = 0


def camera_to_body_rotation(pitch_down: float = 0.0) -> np.ndarray:
    """``R_body_cam`` of a forward camera pitched down by ``pitch_down`` [rad]."""
    c, s = math.cos(pitch_down), math.sin(pitch_down)
    pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # rotation about body y (nose down)
    return pitch @ _R_BODY_CAM


def tag_facing_boat_rotation() -> np.ndarray:
    """``R_trailer_tag`` of a tag facing down the ramp, upright (its x = -y_trailer, y = z, z = -x)."""
    return np.array(Mounting().tag_rotation)


def _object_points(size: float) -> np.ndarray:
    h = size / 2
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


_DETECTOR: cv2.aruco.ArucoDetector | None = None


def _detector() -> cv2.aruco.ArucoDetector:
    global _DETECTOR
    if _DETECTOR is None:
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX  # sub-pixel corners: cm at 20 m
        _DETECTOR = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
                                            params)
    return _DETECTOR


def detect_tags(image: np.ndarray, camera: CameraModel, tag_size: float) -> list[TagDetection]:
    """Detect 36h11 tags in a grey or BGR image and estimate each pose (``SOLVEPNP_IPPE_SQUARE``).

    :param tag_size: black-square edge [m]. Of the two IPPE solutions the one with the lower
        reprojection error is kept.
    """
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners, ids, _ = _detector().detectMarkers(image)
    out: list[TagDetection] = []
    if ids is None:
        return out
    obj = _object_points(tag_size)
    for c, tag_id in zip(corners, ids.reshape(-1)):
        img = c.reshape(4, 2).astype(np.float64)
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img, camera.matrix, camera.dist_coeffs,
                                                    flags=cv2.SOLVEPNP_IPPE_SQUARE)
        candidates = []
        for i in range(n):
            R, _ = cv2.Rodrigues(rvecs[i])
            t = tvecs[i].reshape(3)
            if t[2] <= 0:
                continue  # behind the camera
            candidates.append((float(errs[i][0]), R, t))
        if not candidates:
            continue
        err, R, t = min(candidates, key=lambda x: x[0])
        out.append(TagDetection(int(tag_id), R, t, img, err))
    return out


def _body_in_trailer(R_cam_tag: np.ndarray, t_cam_tag: np.ndarray, m: Mounting) -> tuple[np.ndarray, np.ndarray]:
    R_body_cam = np.array(m.camera_rotation)
    R_tr_tag = np.array(m.tag_rotation)
    # camera in tag: invert tag-in-camera
    R_tag_cam = R_cam_tag.T
    p_tag_cam = -R_cam_tag.T @ t_cam_tag
    R_tr_cam = R_tr_tag @ R_tag_cam
    p_tr_cam = R_tr_tag @ p_tag_cam + np.array(m.tag_position)
    R_tr_body = R_tr_cam @ R_body_cam.T
    p_tr_body = p_tr_cam - R_tr_body @ np.array(m.camera_position)
    return R_tr_body, p_tr_body


def boat_pose(det: TagDetection, m: Mounting, heading: float | None = None) -> tuple[float, float, float]:
    """The boat's CG pose (x [m], y [m], psi [rad]) in the trailer frame from one tag detection.

    Without ``heading`` the full camera-only pose is used. With ``heading`` [rad, trailer frame] from the
    INS/AHRS, only the tag's *position* in the camera frame is used (well observed at any range: bearing
    from the tag centre, range from its size) and the rotation comes from the heading and a level boat;
    far from the tag this is much more accurate, because a small tag's orientation is barely observable.
    """
    if heading is None:
        R, p = _body_in_trailer(det.R_cam_tag, det.t_cam_tag, m)
        return float(p[0]), float(p[1]), math.atan2(R[1, 0], R[0, 0])
    c, s = math.cos(heading), math.sin(heading)
    R_tr_body = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    R_tr_cam = R_tr_body @ np.array(m.camera_rotation)
    p_tr_cam = np.array(m.tag_position) - R_tr_cam @ det.t_cam_tag
    p = p_tr_cam - R_tr_body @ np.array(m.camera_position)
    return float(p[0]), float(p[1]), float(heading)


def render_tag_image(camera: CameraModel, m: Mounting, pose: tuple[float, float, float], *,
                     background: int = 140, noise_sigma: float = 2.0, blur_px: float = 0.8,
                     seed: int = 0) -> np.ndarray:
    """A synthetic grey camera image of the trailer's tag seen from the boat at ``pose`` (x, y, psi).

    The tag with a white quiet zone, mapped through the exact homography of the pinhole camera onto a
    uniform background, with a little blur and Gaussian noise. Used to test :func:`detect_tags` and
    :func:`boat_pose` against known ground truth.
    """
    x, y, psi = pose
    R_tr_body = np.array([[math.cos(psi), -math.sin(psi), 0.0], [math.sin(psi), math.cos(psi), 0.0], [0, 0, 1.0]])
    p_tr_body = np.array([x, y, 0.0])
    R_body_cam = np.array(m.camera_rotation)
    R_tr_cam = R_tr_body @ R_body_cam
    p_tr_cam = p_tr_body + R_tr_body @ np.array(m.camera_position)
    R_tr_tag = np.array(m.tag_rotation)
    R_cam_tag = R_tr_cam.T @ R_tr_tag
    t_cam_tag = R_tr_cam.T @ (np.array(m.tag_position) - p_tr_cam)
    # The 36h11 marker is 8 cells wide including its black border (6x6 data + border); a white quiet
    # zone of 2 cells each side lets the detector find the border. The source is drawn at about the
    # size it will have in the image, so the bilinear warp neither aliases nor blurs it much.
    cells = 8
    obj_marker = _object_points(m.tag_size)
    proj, _ = cv2.projectPoints(obj_marker, cv2.Rodrigues(R_cam_tag)[0], t_cam_tag, camera.matrix,
                                camera.dist_coeffs)
    side_px = float(np.max(np.linalg.norm(np.roll(proj.reshape(4, 2), 1, axis=0) - proj.reshape(4, 2), axis=1)))
    px_per_cell = int(np.clip(round(side_px / cells), 4, 60))
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
                                           m.tag_id, cells * px_per_cell)
    pad = 2 * px_per_cell
    src = cv2.copyMakeBorder(marker, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    n = src.shape[0]
    half = m.tag_size / 2 * (n / (cells * px_per_cell))
    obj = np.array([[-half, half, 0.0], [half, half, 0.0], [half, -half, 0.0], [-half, -half, 0.0]])
    img_pts, _ = cv2.projectPoints(obj, cv2.Rodrigues(R_cam_tag)[0], t_cam_tag, camera.matrix, camera.dist_coeffs)
    # Pixel centres are integers in OpenCV: the source image's outer edges are at -0.5 and n - 0.5.
    src_pts = np.array([[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5], [-0.5, n - 0.5]], dtype=np.float32)
    H = cv2.getPerspectiveTransform(src_pts, img_pts.reshape(4, 2).astype(np.float32))
    size = (camera.width, camera.height)
    warped = cv2.warpPerspective(src, H, size, flags=cv2.INTER_LINEAR, borderValue=0)
    mask = cv2.warpPerspective(np.full_like(src, 255), H, size, flags=cv2.INTER_NEAREST, borderValue=0)
    img = np.where(mask > 0, warped, background).astype(np.float32)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    rng = np.random.default_rng(seed)
    img += rng.normal(0.0, noise_sigma, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)
