"""Camera registration from a ChArUco board (OpenCV's aruco): the camera-to-robot-base transform.

The board is placed at poses the robot knows (in the lab: the TCP touches three of its corners;
in the twin: the fixture's pose). At each placement the camera's view of the board gives
T_camera_board (solvePnP on the ChArUco corners); T_world_camera = T_world_board T_camera_board^-1.
The placements used for the estimate are averaged (mean translation, chordal mean rotation);
the held-out ones measure the residual: where the estimate puts the board against where it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from .contact import CalibrationFailed
from .files import Calibration


@dataclass(frozen=True)
class BoardSpec:
    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_4X4_50"

    def board(self):
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def image(self, px_per_m: float) -> np.ndarray:
        """The board as printed, exactly ``size_m`` at ``px_per_m`` (no margin)."""
        w, h = (int(round(s * px_per_m)) for s in self.size_m)
        return self.board().generateImage((w, h), marginSize=0, borderBits=1)


@dataclass
class BoardView:
    T_camera_board: np.ndarray
    corners: int
    reprojection_px: float


def detect_board(spec: BoardSpec, image: np.ndarray, K: np.ndarray, dist=None, min_corners: int = 8) -> BoardView | None:
    """The board's pose in the camera frame from one colour image, or None if too little is seen."""
    board = spec.board()
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(grey)
    if ids is None or len(ids) < min_corners:
        return None
    obj, img = board.matchImagePoints(corners, ids)
    dist = np.zeros(5) if dist is None else np.asarray(dist, float)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img.reshape(-1, 2)) ** 2, axis=1))))
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(rvec)[0]
    t[:3, 3] = tvec.ravel()
    return BoardView(t, int(len(ids)), err)


def board_pose_from_touches(origin, along_x, along_y) -> np.ndarray:
    """T_world_board from three touched points: the board's origin corner, a point on its x edge
    and one on its y edge (z into the board, as OpenCV's board frame)."""
    o, px, py = (np.asarray(p, float)[:3] for p in (origin, along_x, along_y))
    x = px - o
    x /= np.linalg.norm(x)
    y = py - o
    y -= x * (y @ x)
    y /= np.linalg.norm(y)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2] = x, y, np.cross(x, y)
    t[:3, 3] = o
    return t


@dataclass
class CameraReport:
    T_world_camera: np.ndarray
    reprojection_px: list[float]
    residual_mm: list[float]  # held-out placements: board-corner position error
    residual_deg: list[float]
    used: int
    lines: list[str] = field(default_factory=list)


def _pose_error(a: np.ndarray, b: np.ndarray, corners: np.ndarray) -> tuple[float, float]:
    pa = corners @ a[:3, :3].T + a[:3, 3]
    pb = corners @ b[:3, :3].T + b[:3, 3]
    ang = Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude()
    return float(np.max(np.linalg.norm(pa - pb, axis=1)) * 1000), math.degrees(ang)


def register_camera(spec: BoardSpec, placements, *, unit: str, K: np.ndarray, size, held_out: int = 2,
                    dist=None) -> tuple[Calibration, CameraReport]:
    """``placements``: (T_world_board, colour image) pairs; the last ``held_out`` are only checked."""
    views = []
    for k, (t_wb, image) in enumerate(placements):
        v = detect_board(spec, image, K, dist)
        if v is None:
            raise CalibrationFailed(f"calibration: the board is not visible enough in placement {k + 1}")
        views.append((np.asarray(t_wb, float), v))
    if len(views) - held_out < 1:
        raise CalibrationFailed(f"calibration: {len(views)} placements leave none to estimate from "
                                f"with {held_out} held out")
    fit, check = views[:len(views) - held_out], views[len(views) - held_out:]
    ests = [t_wb @ np.linalg.inv(v.T_camera_board) for t_wb, v in fit]
    t = np.eye(4)
    t[:3, :3] = Rotation.from_matrix([e[:3, :3] for e in ests]).mean().as_matrix()
    t[:3, 3] = np.mean([e[:3, 3] for e in ests], axis=0)
    w, h = spec.size_m
    corners = np.array([[0, 0, 0], [w, 0, 0], [0, h, 0], [w, h, 0]], float)
    res = [_pose_error(t @ v.T_camera_board, t_wb, corners) for t_wb, v in check]
    report = CameraReport(t, [round(v.reprojection_px, 3) for _, v in views], [round(r[0], 3) for r in res],
                          [round(r[1], 4) for r in res], len(fit))
    report.lines = [
        f"camera registration from {len(fit)} board placements ({held_out} held out); reprojection RMS "
        + ", ".join(f"{v.reprojection_px:.2f}" for _, v in views) + " px",
        "held-out residual: " + ", ".join(f"{a:.2f} mm / {b:.3f} deg" for a, b in res),
        "camera position in the base frame " + " ".join(f"{x:+.4f}" for x in t[:3, 3]) + " m",
    ]
    values = {"K": np.round(K, 6).tolist(), "T_world_camera": np.round(t, 7).tolist(), "width": int(size[0]),
              "height": int(size[1])}
    figures = {"board": {"squares": [spec.squares_x, spec.squares_y], "square_m": spec.square_m,
                         "marker_m": spec.marker_m, "dictionary": spec.dictionary},
               "placements": len(views), "held_out": held_out, "reprojection_px": report.reprojection_px,
               "residual_mm": report.residual_mm, "residual_deg": report.residual_deg}
    return Calibration("camera", unit, values, figures), report
