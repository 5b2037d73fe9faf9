"""A RealSense RGB-D camera: colour and depth aligned to colour, the colour intrinsics and the
depth scale. pyrealsense2 is imported only when a camera is opened. Its wheel links against the
system's libusb-1.0; where that is missing we load the copy the ``libusb-package`` wheel ships
(a project dependency), and otherwise say which system package to install.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .interfaces import Camera, DeviceError, NothingToOpen, RGBDFrame
from .realsense_playback import RecordingPlayer, frame_arrays, stream_setup

_playing: Path | None = None  # the recording open now, if any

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
    """``T_world_camera`` (4x4, the robot base as world) comes from ``dagrd calibrate camera``.

    ``recording``: play a librealsense recording (``.db3``; older SDKs wrote ``.bag``) instead
    of a live camera, pair by pair, as fast as it is read; its registration comes from
    ``T_world_camera`` or, if that is None, from the ``<recording>.json`` that
    ``write_recording`` leaves beside it. Recordings play in a child process
    (``drivers.realsense_playback``: librealsense's playback crashes now and then as it closes),
    one at a time: two players open at once stopped each other for good once one had read its
    queue full (librealsense 2.59)."""

    def __init__(self, serial: str | None = None, *, width: int = 640, height: int = 480, fps: int = 30,
                 T_world_camera=None, timeout_s: float = 2.0, recording: str | None = None):
        self.serial, self.width, self.height, self.fps = serial, width, height, fps
        self.recording = None if recording is None else Path(recording)
        self.name = (f"RealSense recording {recording}" if recording else
                     f"RealSense {serial}" if serial else "RealSense")
        self.T_world_camera = None if T_world_camera is None else np.asarray(T_world_camera, float)
        self.timeout_s = timeout_s
        self._pipe = self._align = self._player = None
        self.K: np.ndarray | None = None
        self.depth_scale: float | None = None

    def connect(self) -> None:
        if self.recording is not None:
            self._open_recording()
            return
        rs = load_pyrealsense2()
        cfg = rs.config()
        found = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        if not found:
            raise DeviceError(f"{self.name}: no RealSense camera found (check the USB 3 cable and udev rules)")
        if self.serial is not None and self.serial not in found:
            raise DeviceError(f"{self.name}: serial {self.serial} not found; connected: {', '.join(found)}")
        if self.serial is not None:
            cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as e:
            raise DeviceError(f"{self.name}: cannot start {self.width}x{self.height}@{self.fps} streams ({e})") from e
        depth, color = profile.get_stream(rs.stream.depth), profile.get_stream(rs.stream.color)
        self.K, self.depth_scale, self._align = stream_setup(rs, profile.get_device(), depth, color)
        self._pipe = pipe

    def _open_recording(self) -> None:
        global _playing
        if not self.recording.is_file():
            raise DeviceError(f"{self.name}: no such file")
        if _playing is not None:
            raise DeviceError(f"{self.name}: {_playing} is still open; librealsense blocks two recordings "
                              "played at once, so play them one after the other")
        if self.T_world_camera is None:
            self.T_world_camera = _sidecar_registration(self.recording)
        player = RecordingPlayer(self.recording, self.name, self.timeout_s)
        self.K, self.depth_scale = player.open()
        self._player, _playing = player, self.recording

    @property
    def connected(self) -> bool:
        return self._pipe is not None or self._player is not None

    def close(self) -> None:
        global _playing
        if self._pipe is not None:
            self._pipe.stop()
            self._pipe = None
        if self._player is not None:
            try:
                self._player.close()
            finally:  # a close that failed still lets the next recording open
                self._player = _playing = None

    def capture(self) -> RGBDFrame:
        self._require_connected()
        if self.T_world_camera is None:
            raise DeviceError(f"{self.name}: no camera-to-robot registration (run `dagrd calibrate camera` and "
                              "name the calibration in lab.toml)")
        if self._player is not None:
            color, depth = self._player.next_frames()
        else:
            ok, frames = self._pipe.try_wait_for_frames(int(self.timeout_s * 1000))
            if not ok:
                raise DeviceError(f"{self.name}: no frames within {self.timeout_s} s")
            color, depth = frame_arrays(frames, self._align, self.depth_scale)
        return RGBDFrame(color, depth, self.K.copy(), self.T_world_camera.copy(), time.monotonic())


def _sidecar_registration(recording: Path) -> np.ndarray:
    side = recording.with_name(recording.name + ".json")
    if not side.is_file():
        raise DeviceError(f"RealSense recording {recording}: no camera registration: give the lab config "
                          f"(its camera calibration) or keep {side.name} beside the recording")
    try:
        T = np.asarray(json.loads(side.read_text())["T_world_camera"], float)
    except (ValueError, KeyError, TypeError) as e:
        raise DeviceError(f"{side}: field 'T_world_camera' is missing or not a 4x4 matrix ({e})") from e
    if T.shape != (4, 4):
        raise DeviceError(f"{side}: field 'T_world_camera' is not a 4x4 matrix")
    return T


def write_recording(path, frames, *, serial: str = "recorded", depth_scale: float = 0.001, repeat: int = 1) -> Path:
    """Write RGB-D frames (``RGBDFrame``s of one camera: colour, depth in m aligned to it, K)
    as a librealsense recording through its ``software_device`` and ``recorder``: a depth and
    an RGB sensor as on a D400, depth in z16 at ``depth_scale``, identity extrinsics (the depth
    is already aligned), each frame ``repeat`` times, depth and colour of one frame with the
    same timestamp and frame number. ``T_world_camera`` goes to ``<path>.json``.
    The installed librealsense writes its sqlite format; name the file ``.db3``."""
    rs = load_pyrealsense2()
    path = Path(path)
    if path.suffix != ".db3":  # librealsense 2.59's recorder: "Output file must have .db3 extension"
        raise ValueError(f"{path}: a RealSense recording is written as .db3 (this librealsense writes no .bag)")
    if not frames:
        raise ValueError("write_recording: no frames")
    h, w = frames[0].depth_m.shape
    K = np.asarray(frames[0].K, float)
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    intr.model, intr.coeffs = rs.distortion.brown_conrady, [0.0] * 5
    dev = rs.software_device()
    dev.register_info(rs.camera_info.serial_number, serial)
    depth_sensor, color_sensor = dev.add_sensor("Stereo Module"), dev.add_sensor("RGB Camera")
    depth_sensor.add_read_only_option(rs.option.depth_units, depth_scale)
    profiles = []
    for uid, (sensor, kind, fmt, bpp) in enumerate(((depth_sensor, rs.stream.depth, rs.format.z16, 2),
                                                   (color_sensor, rs.stream.color, rs.format.rgb8, 3))):
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = kind, 0, uid, w, h, 30, bpp, fmt
        vs.intrinsics = intr
        profiles.append(sensor.add_video_stream(vs))
    same = rs.extrinsics()
    same.rotation, same.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
    profiles[0].register_extrinsics_to(profiles[1], same)
    dev.create_matcher(rs.matchers.dlr_c)
    path.unlink(missing_ok=True)
    recorder = rs.recorder(str(path), dev)
    sink = rs.syncer()
    for sensor, prof in zip((depth_sensor, color_sensor), profiles):
        sensor.open(prof)
        sensor.start(sink)
    n = 0
    for f in frames:
        depth = np.round(np.nan_to_num(np.asarray(f.depth_m, float)) / depth_scale)
        payloads = (np.clip(depth, 0, 65535).astype(np.uint16), np.ascontiguousarray(f.color, np.uint8))
        for _ in range(repeat):
            for sensor, prof, data, bpp in zip((depth_sensor, color_sensor), profiles, payloads, (2, 3)):
                vf = rs.software_video_frame()
                vf.pixels, vf.bpp, vf.stride = data, bpp, w * bpp
                vf.timestamp, vf.frame_number = 1000.0 + 33.3 * n, n
                vf.domain, vf.profile = rs.timestamp_domain.hardware_clock, prof.as_video_stream_profile()
                if sensor is depth_sensor:
                    vf.depth_units = depth_scale
                sensor.on_video_frame(vf)
            n += 1
    for sensor in (depth_sensor, color_sensor):
        sensor.stop()
        sensor.close()
    recorder.pause()
    del recorder
    path.with_name(path.name + ".json").write_text(json.dumps(
        {"serial": serial, "T_world_camera": np.asarray(frames[0].T_world_camera, float).round(6).tolist()}) + "\n")
    return path


class RecordingPerCaptureCamera(NothingToOpen, Camera):
    """A camera whose every capture is a fresh RealSense recording, played back through
    ``RealSenseCamera`` as ``dagrd capture --recording`` plays one: the virtual lab's cameras,
    which render each capture where the physics runs. ``request()`` returns the recording's path
    once it is written; its registration comes from the recording's ``.json``."""

    def __init__(self, name: str, request):
        self.name, self._request = name, request

    def capture(self) -> RGBDFrame:
        self._require_connected()
        player = RealSenseCamera(recording=self._request())
        player.connect()
        try:
            return player.capture()
        finally:
            player.close()
