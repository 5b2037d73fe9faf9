"""RealSense recordings played back in a child process.

pyrealsense2 2.59.1 segfaults now and then as a playback closes: twice in ten full suite runs
under load (``sensor.stop``/``close`` after a capture, in the lab check's camera check and in
``dagrd capture --recording``), once more in CI, never in about 700 captures on their own. It
takes the whole process with it, and a virtual lab's cameras are all played back, so a trial
against one could die with its arm mid-motion. Here librealsense runs in one child of this
process, started with the first recording opened; when that child dies or hangs, a fresh one
takes the recording up at the pair after the last one handed over (a file reads the same
again), once per recording, and says so on stderr.
"""

from __future__ import annotations

import atexit
import os
import signal
import sys
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from .child_process import exit_cause, spawn
from .interfaces import DeviceError

PLAYBACK_QUEUE = 8  # frames a recording's player reads ahead; it then waits for the reader
STOPPED_GRACE_S = 1.0  # how long a stopped player's last frames may take to reach the queue
OPEN_LIMIT_S = 30.0  # a fresh child's first answer: an interpreter, numpy and librealsense, on a busy machine
CLOSE_LIMIT_S = 10.0
HANG_MARGIN_S = 10.0  # a pair not answered within the player's own timeouts and this has hung


def same_view(depth_profile, color_profile) -> bool:
    """Depth already aligned to colour: the same intrinsics and identity extrinsics."""
    a, b = depth_profile.get_intrinsics(), color_profile.get_intrinsics()
    ext = depth_profile.get_extrinsics_to(color_profile)
    same_k = (a.width, a.height, a.fx, a.fy, a.ppx, a.ppy) == (b.width, b.height, b.fx, b.fy, b.ppx, b.ppy)
    return same_k and np.allclose(ext.rotation, np.eye(3).ravel()) and np.allclose(ext.translation, 0.0)


def stream_setup(rs, device, depth_profile, color_profile):
    """A camera's colour intrinsics (3x3), depth scale (m per unit) and the aligner its depth
    needs: None where the depth is already aligned (rs.align would still smear each depth edge
    by a pixel)."""
    cs, ds = color_profile.as_video_stream_profile(), depth_profile.as_video_stream_profile()
    i = cs.get_intrinsics()
    K = np.array([[i.fx, 0.0, i.ppx], [0.0, i.fy, i.ppy], [0.0, 0.0, 1.0]])
    align = None if same_view(ds, cs) else rs.align(rs.stream.color)
    return K, float(device.first_depth_sensor().get_depth_scale()), align


def frame_arrays(frames, align, depth_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """A frameset as colour (HxWx3 uint8) and depth in m aligned to it (HxW float32)."""
    aligned = frames if align is None else align.process(frames)
    color = np.asanyarray(aligned.get_color_frame().get_data()).copy()
    depth = np.asanyarray(aligned.get_depth_frame().get_data()).astype(np.float32) * np.float32(depth_scale)
    return color, depth


# ----- the child: librealsense's player ------------------------------------------------------

class Playback:
    """Every frame of one recording, in order, as a file should replay. The pipeline is not used
    for playback: with two recordings open it handed out nothing from one of them in 3 of 20
    tries (librealsense 2.59). The player is set not to run in real time before any sensor
    starts, its frames go to a queue, and depth and colour are paired by timestamp."""

    def __init__(self, path: Path, name: str, timeout_s: float):
        self.path, self.name, self.timeout_s = Path(path), name, timeout_s
        self._sensors = self._queue = self._player = self._join = self._align = None
        self._pending: dict = {}
        self.depth_scale = 1.0

    def open(self) -> tuple[list, float]:
        """Returns the colour intrinsics (3x3, as lists) and the depth scale (m per unit)."""
        from .realsense import load_pyrealsense2

        rs = load_pyrealsense2()
        try:
            dev = rs.context().load_device(str(self.path))
        except RuntimeError as e:
            raise DeviceError(f"{self.name}: cannot play it ({e})") from e
        player = dev.as_playback()
        player.set_real_time(False)
        wanted, sensors = {}, []
        for sensor in dev.query_sensors():
            profiles = [p for p in sensor.get_stream_profiles() if p.stream_type() in (rs.stream.depth, rs.stream.color)]
            if profiles:
                sensor.open(profiles)
                sensors.append(sensor)
                wanted.update({p.stream_type(): p for p in profiles})
        missing = [n for n, k in (("depth", rs.stream.depth), ("colour", rs.stream.color)) if k not in wanted]
        if missing:
            for sensor in sensors:
                sensor.close()
            raise DeviceError(f"{self.name}: the recording holds no {' or '.join(missing)} stream")
        self._queue = rs.frame_queue(PLAYBACK_QUEUE, keep_frames=True)
        # The player runs from the first sensor's start: paused until every sensor listens, or a
        # busy machine loses the frames it dispatches to a sensor not yet started.
        player.pause()
        for sensor in sensors:
            sensor.start(self._queue)
        player.resume()
        K, self.depth_scale, self._align = stream_setup(rs, dev, wanted[rs.stream.depth], wanted[rs.stream.color])
        self._player, self._sensors, self._pending = player, sensors, {}
        self._join = _Joiner(rs)
        return K.tolist(), self.depth_scale

    def next_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """The next pair as colour (HxWx3 uint8) and depth in m aligned to it (HxW float32)."""
        return frame_arrays(self._join(*self._next_pair()), self._align, self.depth_scale)

    def _next_pair(self):
        """The next depth and colour frames taken within half a frame period of each other;
        a frame with no such partner is skipped."""
        from .realsense import load_pyrealsense2

        rs = load_pyrealsense2()
        kinds = {rs.stream.depth: "depth", rs.stream.color: "color"}
        deadline = time.monotonic() + self.timeout_s
        while True:
            ok, f = self._queue.try_wait_for_frame(100)
            if not ok and self._player.current_status() == rs.playback_status.stopped:
                # The player stops once it has read the file; its last frames can still be on their
                # way to the queue (seen on a busy machine: a one-frame recording lost its frame).
                ok, f = self._queue.try_wait_for_frame(int(STOPPED_GRACE_S * 1000))
                if not ok:
                    raise DeviceError(f"{self.name}: the recording holds no more frames")
            if not ok:
                if time.monotonic() > deadline:
                    raise DeviceError(f"{self.name}: the recording holds no more frames")
                continue
            deadline = time.monotonic() + self.timeout_s
            self._pending[kinds[f.get_profile().stream_type()]] = f
            if len(self._pending) < 2:
                continue
            d, c = self._pending["depth"], self._pending["color"]
            fps = d.get_profile().fps() or 30
            if abs(d.get_timestamp() - c.get_timestamp()) <= 500.0 / fps:
                self._pending = {}
                return d, c
            del self._pending["depth" if d.get_timestamp() < c.get_timestamp() else "color"]

    def close(self) -> None:
        if self._sensors is None:
            return
        # The frames this side holds go first (paired, joined or queued), then every sensor
        # stops before any closes.
        self._pending, self._join = {}, None
        while self._queue.poll_for_frame():
            pass
        for sensor in self._sensors:
            sensor.stop()
        for sensor in self._sensors:
            sensor.close()
        self._sensors = self._queue = self._player = None


class _Joiner:
    """A depth and a colour frame as one frameset, the form rs.align takes."""

    def __init__(self, rs):
        self._pair = ()
        self._out = rs.frame_queue(1, keep_frames=True)
        self._block = rs.processing_block(lambda f, src: src.frame_ready(src.allocate_composite_frame(self._pair)))
        self._block.start(self._out)

    def __call__(self, depth, color):
        self._pair = (depth, color)
        self._block.invoke(depth)
        ok, joined = self._out.try_wait_for_frame(1000)
        self._pair = ()
        if not ok:
            raise DeviceError("RealSense: could not join a depth and a colour frame")
        return joined.as_frameset()


def _serve(fd: int) -> None:
    """The child: one recording at a time; a call (name, args) is answered ("ok", value) or
    ("err", exception). It ends with os._exit, never through librealsense's teardown."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    conn = Connection(fd)
    player: Playback | None = None
    while True:
        try:
            name, args = conn.recv()
        except EOFError:
            os._exit(0)
        try:
            value = None
            if name == "open":
                if player is not None:
                    player.close()
                player = None
                opening = Playback(*args)
                value = opening.open()
                player = opening
            elif name == "next":
                value = player.next_frames()
            elif name == "close" and player is not None:
                player.close()
                player = None
            reply = ("ok", value)
        except Exception as e:
            reply = ("err", e)
        try:
            conn.send(reply)
        except OSError:  # the parent gave up on this call (Ctrl-C, SIGTERM) or is gone: nothing to say
            os._exit(0)


# ----- the parent: one child for every recording of this process ------------------------------

class PlayerDied(Exception):
    """The player process died or hung (and was killed) during a call."""


class _Child:
    def __init__(self):
        self.pid = os.getpid()  # whose child it is: a forked copy of this process starts its own
        self.proc, self.conn = spawn("drivers.realsense_playback", "_serve")
        self.ended = False

    def call(self, name: str, args: tuple, limit_s: float):
        try:
            self.conn.send((name, args))
            deadline = time.monotonic() + limit_s
            while not self.conn.poll(0.05):
                if self.proc.poll() is not None:
                    raise PlayerDied(exit_cause(self.proc))
                if time.monotonic() > deadline:
                    raise PlayerDied(f"no answer within {limit_s:.0f} s (hung)")
            status, value = self.conn.recv()
        except (EOFError, OSError):
            self.end()
            raise PlayerDied(exit_cause(self.proc)) from None
        except BaseException:  # hung, dead, or Ctrl-C: its answer would be read as the next call's
            self.end()
            raise
        if status == "err":
            raise value
        return value

    def end(self) -> None:
        self.ended = True
        self.conn.close()
        try:
            self.proc.wait(1.0)
        except Exception:
            self.proc.kill()
            self.proc.wait()


_child: _Child | None = None
_child_lock = threading.Lock()


def _call(name: str, args: tuple, limit_s: float):
    """A call on this process's player, started if none runs (a close needs none)."""
    global _child
    with _child_lock:
        if _child is None or _child.pid != os.getpid():
            if name == "close":
                return None
            _child = _Child()
        try:
            return _child.call(name, args, limit_s)
        finally:
            if _child.ended:  # died, hung or given up on (Ctrl-C): the next call starts a fresh one
                _child = None


def player_pid() -> int | None:
    """The player process's id, if one runs (tests kill it to see a recording carry on)."""
    return _child.proc.pid if _child is not None and _child.proc.poll() is None else None


@atexit.register
def _end_child() -> None:
    if _child is not None and _child.pid == os.getpid():
        _child.end()


class RecordingPlayer:
    """One recording, played in the child, taken up where it was if the child dies."""

    def __init__(self, path: Path, name: str, timeout_s: float):
        self._args = (str(path), name, timeout_s)
        self.name = name
        self._next_limit_s = timeout_s + STOPPED_GRACE_S + HANG_MARGIN_S
        self.delivered = 0
        self.restarted = False

    def open(self) -> tuple[np.ndarray, float]:
        K, scale = self._resumed("open", lambda: _call("open", self._args, OPEN_LIMIT_S))
        return np.array(K, float), scale

    def next_frames(self) -> tuple[np.ndarray, np.ndarray]:
        frames = self._resumed("next", lambda: _call("next", (), self._next_limit_s))
        self.delivered += 1
        return frames

    def close(self) -> None:
        try:
            _call("close", (), CLOSE_LIMIT_S)
        except PlayerDied as e:  # every pair taken was handed over already
            self._say(f"died during close ({e}); nothing was lost")

    def _resumed(self, what: str, call):
        try:
            return call()
        except PlayerDied as e:
            if self.restarted:
                raise DeviceError(f"{self.name}: the player process died again during {what} ({e})") from None
            self.restarted = True
            self._say(f"died during {what} ({e}); a fresh one takes the recording up at pair {self.delivered + 1}")
        try:
            meta = _call("open", self._args, OPEN_LIMIT_S)
            for _ in range(self.delivered):
                _call("next", (), self._next_limit_s)
            return meta if what == "open" else call()
        except PlayerDied as e:
            raise DeviceError(f"{self.name}: the player process died again during {what} ({e})") from None

    def _say(self, what: str) -> None:
        print(f"{self.name}: librealsense's player process {what}", file=sys.stderr, flush=True)
