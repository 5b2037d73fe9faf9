"""The twin's calibration rig: the robot and its sensors with a static press block and a printed
ChArUco board on the table, and one camera that sees the board's print at calibration resolution."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .arm import TwinArm
from .camera import DEFAULT_CAMERAS
from .fixtures import Fixture, TexturedCamera, board_top_pose, place_fixture
from .gripper import TwinGripper
from .scene import SceneConfig
from .sensors import FSRResponse, TwinFSR, TwinWrench, WrenchNoise
from .sim import TwinSim

BLOCK = Fixture("press_block", (0.05, 0.05, 0.04))
BLOCK_XY = (0.45, 0.28)


class CalibrationRig:
    """``board_image`` (grey, ``board_px_per_m``) is printed on a board of ``board_size_m``."""

    def __init__(self, board_size_m, board_image: np.ndarray, board_px_per_m: float, *, seed: int = 0,
                 camera_resolution=(1280, 960), fsr: FSRResponse | None = None, wrench: WrenchNoise | None = None):
        cfg = SceneConfig()
        self.board = Fixture("board", (board_size_m[0] / 2, board_size_m[1] / 2, 0.0015), (1, 1, 1, 1))
        self.sim = TwinSim(cfg, [(BLOCK, (*BLOCK_XY, 0.0)), (self.board, (0.55, -0.1, 0.0))])
        self.arm = TwinArm(self.sim)
        self.gripper = TwinGripper(self.sim)
        self.fsr = TwinFSR(self.sim, response=fsr or FSRResponse(), seed=seed)
        self.wrench = TwinWrench(self.sim, noise=wrench or WrenchNoise(), seed=seed + 1)
        spec = replace(DEFAULT_CAMERAS[0], width=camera_resolution[0], height=camera_resolution[1])
        self.camera = TexturedCamera(self.sim, spec, {"board": (board_image, board_px_per_m)}, seed=seed + 2)
        for dev in (self.arm, self.gripper, self.camera):
            dev.connect()
        self.gripper.activate()
        self.block_top = cfg.table_z + 2 * BLOCK.half[2]

    def place_board(self, x: float, y: float, yaw: float) -> np.ndarray:
        """Move the board and return its ``T_world_board`` (the twin knows it exactly)."""
        place_fixture(self.sim, "board", x, y, yaw)
        return board_top_pose(self.sim, "board")

    @property
    def T_world_camera(self) -> np.ndarray:
        return self.camera.T.copy()
