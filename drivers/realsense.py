"""A RealSense RGB-D camera: colour and depth aligned to colour, the colour intrinsics and the
depth scale. pyrealsense2 is imported only when a camera is opened. Its wheel links against the
system's libusb-1.0; where that is missing we load the copy the ``libusb-package`` wheel ships
(a project dependency), and otherwise say which system package to install.
"""

from __future__ import annotations

import time

import numpy as np

from .interfaces import Camera, DeviceError, RGBDFrame

LIBUSB_HINT = "libusb-1.0 (Debian/Ubuntu: sudo apt install libusb-1.0-0; Fedora: sudo dnf install libusb1)"


def load_pyrealsense2():
    """The pyrealsense2 module, or a DeviceError that names what is missing."""
    try:
        import pyrealsense2 as rs
        return rs
    except ImportError as first:
        if "libusb" not in str(first):
            raise DeviceError(f"RealSense: pyrealsense2 is not importable ({first}); pip install pyrealsense2 "
                              "(wheels exist for x86-64 Linux and Windows)") from first
        try:
            import ctypes

            import libusb_package

            ctypes.CDLL(str(libusb_package.get_library_path()), mode=ctypes.RTLD_GLOBAL)
            import pyrealsense2 as rs
            return rs
        except (ImportError, OSError, TypeError) as e:
            raise DeviceError(f"RealSense: pyrealsense2 cannot load {LIBUSB_HINT.split(' (')[0]} ({first}); "
                              f"install {LIBUSB_HINT}") from e


class RealSenseCamera(Camera):
    """``T_world_camera`` (4x4, the robot base as world) comes from ``dagrd calibrate camera``."""

    def __init__(self, serial: str | None = None, *, width: int = 640, height: int = 480, fps: int = 30,
                 T_world_camera=None, timeout_s: float = 2.0):
        self.serial, self.width, self.height, self.fps = serial, width, height, fps
        self.name = f"RealSense {serial}" if serial else "RealSense"
        self.T_world_camera = None if T_world_camera is None else np.asarray(T_world_camera, float)
        self.timeout_s = timeout_s
        self._pipe = self._align = None
        self.K: np.ndarray | None = None
        self.depth_scale: float | None = None

    def connect(self) -> None:
        rs = load_pyrealsense2()
        found = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        if not found:
            raise DeviceError(f"{self.name}: no RealSense camera found (check the USB 3 cable and udev rules)")
        if self.serial is not None and self.serial not in found:
            raise DeviceError(f"{self.name}: serial {self.serial} not found; connected: {', '.join(found)}")
        cfg = rs.config()
        if self.serial is not None:
            cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as e:
            raise DeviceError(f"{self.name}: cannot start {self.width}x{self.height}@{self.fps} streams ({e})") from e
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        i = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.K = np.array([[i.fx, 0.0, i.ppx], [0.0, i.fy, i.ppy], [0.0, 0.0, 1.0]])
        self._align = rs.align(rs.stream.color)
        self._pipe = pipe

    @property
    def connected(self) -> bool:
        return self._pipe is not None

    def close(self) -> None:
        if self._pipe is not None:
            self._pipe.stop()
            self._pipe = None

    def capture(self) -> RGBDFrame:
        self._require_connected()
        if self.T_world_camera is None:
            raise DeviceError(f"{self.name}: no camera-to-robot registration (run `dagrd calibrate camera` and "
                              "name the calibration in lab.toml)")
        try:
            frames = self._pipe.wait_for_frames(int(self.timeout_s * 1000))
        except RuntimeError as e:
            raise DeviceError(f"{self.name}: no frames within {self.timeout_s} s ({e})") from e
        aligned = self._align.process(frames)
        color = np.asanyarray(aligned.get_color_frame().get_data()).copy()
        depth = np.asanyarray(aligned.get_depth_frame().get_data()).astype(np.float32) * np.float32(self.depth_scale)
        return RGBDFrame(color, depth, self.K.copy(), self.T_world_camera.copy(), time.monotonic())
