"""The RealSense driver's lazy import and its errors (no camera is attached in CI)."""

import builtins
import os
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.interfaces import DeviceError, NotConnectedError, RGBDFrame
from drivers import realsense_playback
from drivers.realsense import RealSenseCamera, load_pyrealsense2, write_recording
from drivers.realsense_playback import Playback, player_pid


def test_without_a_camera_connect_says_none_was_found():
    try:
        load_pyrealsense2()
    except DeviceError as e:  # no wheel for this platform: the error must say so
        assert "pip install pyrealsense2" in str(e)
        return
    with pytest.raises(DeviceError, match="no RealSense camera found"):
        RealSenseCamera().connect()


def test_capture_needs_a_connection():
    with pytest.raises(NotConnectedError, match="RealSense 123: not connected"):
        RealSenseCamera("123").capture()


def test_a_missing_libusb_names_the_system_package(monkeypatch):
    real_import = builtins.__import__

    def fake_import(name, *a, **kw):
        if name == "pyrealsense2":
            raise ImportError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")
        if name == "libusb_package":
            raise ImportError("No module named 'libusb_package'")
        return real_import(name, *a, **kw)

    monkeypatch.delitem(sys.modules, "pyrealsense2", raising=False)
    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(DeviceError, match="apt install libusb-1.0-0"):
        load_pyrealsense2()


def test_a_missing_wheel_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(DeviceError, match="pip install pyrealsense2"):
        load_pyrealsense2()


# --- recordings: frames made with pyrealsense2's software_device, written by its recorder,
# played back by the driver -------------------------------------------------------------------

D435_K = np.array([[615.2, 0.0, 320.4], [0.0, 615.5, 239.6], [0.0, 0.0, 1.0]])  # a D435's 640x480 colour


def _rs_or_skip():
    try:
        return load_pyrealsense2()
    except DeviceError as e:
        pytest.skip(f"pyrealsense2 unavailable here: {e}")


def _frame(seed):
    rng = np.random.default_rng(seed)
    color = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    v, u = np.mgrid[0:480, 0:640]
    depth = (0.6 + 0.0004 * v + 0.01 * np.sin(u / 40.0)).astype(np.float32)
    depth[:20] = 0.0  # no return
    T = np.eye(4)
    T[:3, 3] = (0.9, 0.1, 0.5)
    return RGBDFrame(color, depth, D435_K, T, 0.0)


def test_a_recording_plays_back_frame_for_frame(tmp_path):
    _rs_or_skip()
    frames = [_frame(0), _frame(1), _frame(2)]
    path = write_recording(tmp_path / "lab.db3", frames, serial="112233")
    cam = RealSenseCamera(recording=str(path))
    with cam:
        for k, f in enumerate(frames):  # each frame once, in order, depth with its own colour
            got = cam.capture()
            assert np.array_equal(got.color, f.color), k
            assert np.abs(got.depth_m - f.depth_m).max() <= 0.0005 + 1e-6  # 1 mm depth units
            assert np.allclose(got.K, D435_K, atol=1e-4) and np.allclose(got.T_world_camera, f.T_world_camera)
        with pytest.raises(DeviceError, match="recording .*lab.db3: the recording holds no more frames"):
            cam.capture()


def test_a_recording_without_its_registration_or_file_says_what_is_missing(tmp_path):
    _rs_or_skip()
    path = write_recording(tmp_path / "lab.db3", [_frame(0)])
    (tmp_path / "lab.db3.json").unlink()
    with pytest.raises(DeviceError, match="no camera registration: give the lab config .*lab.db3.json"):
        RealSenseCamera(recording=str(path)).connect()
    cam = RealSenseCamera(recording=str(path), T_world_camera=np.eye(4))  # the lab config's registration
    with cam:
        assert np.allclose(cam.capture().T_world_camera, np.eye(4))
    with pytest.raises(ValueError, match=r"lab.bag: a RealSense recording is written as \.db3"):
        write_recording(tmp_path / "lab.bag", [_frame(0)])
    with pytest.raises(DeviceError, match="none.db3: no such file"):
        RealSenseCamera(recording=str(tmp_path / "none.db3")).connect()


def test_recordings_play_one_at_a_time_each_from_its_first_frame(tmp_path):
    """Two players open at once hang librealsense 2.59: the second is refused by name, and each
    played alone gives its one frame (the pipeline had lost it in 3 of 20 tries)."""
    _rs_or_skip()
    paths = [write_recording(tmp_path / f"cam{k}.db3", [_frame(k)]) for k in range(2)]
    with RealSenseCamera(recording=str(paths[0])):
        with pytest.raises(DeviceError, match=r"cam0.db3 is still open; .* one after the other"):
            RealSenseCamera(recording=str(paths[1])).connect()
    for _ in range(5):
        for k, path in enumerate(paths):
            with RealSenseCamera(recording=str(path)) as cam:
                assert np.array_equal(cam.capture().color, _frame(k).color)


def test_a_recording_carries_on_in_a_fresh_player_when_its_player_process_dies(tmp_path, capfd):
    """librealsense's playback segfaults now and then as it closes (in 1 of about 10 suite runs
    under load): the player runs in a child, and a fresh one takes the recording up at the next
    pair, once; a second death is an error that names the recording. This process lives on."""
    _rs_or_skip()
    frames = [_frame(k) for k in range(4)]
    path = write_recording(tmp_path / "lab.db3", frames)
    with RealSenseCamera(recording=str(path)) as cam:
        assert np.array_equal(cam.capture().color, frames[0].color)
        os.kill(player_pid(), signal.SIGSEGV)
        assert np.array_equal(cam.capture().color, frames[1].color)
        assert "killed by SIGSEGV); a fresh one takes the recording up at pair 2" in capfd.readouterr().err
        assert np.array_equal(cam.capture().color, frames[2].color)
        os.kill(player_pid(), signal.SIGSEGV)
        with pytest.raises(DeviceError, match=r"recording .*lab.db3: the player process died again during next "
                                              r"\(killed by SIGSEGV\)"):
            cam.capture()
    with RealSenseCamera(recording=str(path)) as cam:  # the next recording gets a fresh player
        assert np.array_equal(cam.capture().color, frames[0].color)
        os.kill(player_pid(), signal.SIGSEGV)
    assert "died during close (killed by SIGSEGV); nothing was lost" in capfd.readouterr().err


def test_a_hung_player_process_is_killed_and_the_recording_goes_on(tmp_path, monkeypatch, capfd):
    _rs_or_skip()
    monkeypatch.setattr(realsense_playback, "HANG_MARGIN_S", 0.5)
    frames = [_frame(k) for k in range(2)]
    path = write_recording(tmp_path / "lab.db3", frames)
    with RealSenseCamera(recording=str(path), timeout_s=0.5) as cam:
        cam.capture()
        hung = player_pid()
        os.kill(hung, signal.SIGSTOP)
        assert np.array_equal(cam.capture().color, frames[1].color)
        assert player_pid() != hung
    assert "no answer within 2 s (hung)" in capfd.readouterr().err


def test_a_ctrl_c_while_a_capture_waits_leaves_no_answer_behind_for_the_next_call(tmp_path, capfd):
    """Given up on mid-call, the player is ended and forgotten: its late answer cannot be read
    as the next call's, and neither the close nor the next recording reports a death."""
    _rs_or_skip()
    import threading

    frames = [_frame(k) for k in range(2)]
    path = write_recording(tmp_path / "lab.db3", frames)
    cam = RealSenseCamera(recording=str(path))
    cam.connect()
    waiting = player_pid()
    os.kill(waiting, signal.SIGSTOP)  # the capture below waits on it
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)).start()
        with pytest.raises(KeyboardInterrupt):
            cam.capture()
    finally:
        signal.signal(signal.SIGINT, before)
        cam.close()
    assert player_pid() is None
    with RealSenseCamera(recording=str(path)) as again:  # a fresh player from the start, not a restart
        assert np.array_equal(again.capture().color, frames[0].color) and player_pid() != waiting
    assert "player process" not in capfd.readouterr().err  # nothing died: it was ended on purpose


def test_a_player_whose_parent_gave_up_on_its_answer_ends_without_a_word(tmp_path, capfd):
    """The trial's SIGTERM or Ctrl-C ends the call it waited on and closes the pipe while the
    player may still be answering: the player must end quietly, not print its broken pipe
    into the operator's terminal (seen in a stress run)."""
    _rs_or_skip()
    from drivers.child_process import spawn

    path = write_recording(tmp_path / "lab.db3", [_frame(0)])
    proc, conn = spawn("drivers.realsense_playback", "_serve")
    conn.send(("open", (str(path), "RealSense recording lab.db3", 2.0)))
    conn.close()  # given up on before the answer came
    assert proc.wait(30) == 0
    assert "Traceback" not in capfd.readouterr().err


def test_dagrd_capture_replays_a_recorded_capture(tmp_path, capsys):
    _rs_or_skip()
    import json

    from trials.cli import main

    assert main(["capture", "--backend", "sim", "--object", "hammer", "--record", "--out", str(tmp_path / "a")]) == 0
    printed = capsys.readouterr().out
    assert f"replay: dagrd capture --recording {tmp_path / 'a' / 'camera0.db3'}" in printed
    recs = [str(tmp_path / "a" / f"camera{k}.db3") for k in (0, 1)]
    argv = ["capture", "--out", str(tmp_path / "b")] + [x for r in recs for x in ("--recording", r)]
    assert main(argv) == 0
    assert "dagrd trial --backend real --config lab.toml --object hammer" in capsys.readouterr().out
    a, b = (json.loads((tmp_path / d / "capture.json").read_text()) for d in "ab")
    assert abs(a["points"] - b["points"]) <= 0.01 * a["points"]  # depth quantised to 1 mm on the way
    assert [c["object_box"] for c in a["cameras"]] == [c["object_box"] for c in b["cameras"]]


def test_a_stopped_player_still_hands_over_the_frames_on_their_way():
    """The player reports stopped once it has read the file, while its last frames may still be
    on their way to the queue (a busy machine): they are waited for, not lost as "no more frames"."""
    rs = _rs_or_skip()

    class Frame:
        def __init__(self, kind, t):
            self.kind, self.t = kind, t

        def get_profile(self):
            return self

        def stream_type(self):
            return self.kind

        def fps(self):
            return 30

        def get_timestamp(self):
            return self.t

    class LateQueue:  # the first wait comes back empty: the frames are still in flight
        def __init__(self, frames):
            self.frames, self.waits = list(frames), 0

        def try_wait_for_frame(self, ms):
            self.waits += 1
            if self.waits == 1 or not self.frames:
                return False, None
            return True, self.frames.pop(0)

    class StoppedPlayer:
        def current_status(self):
            return rs.playback_status.stopped

    player = Playback(Path("late.db3"), "RealSense recording late.db3", 2.0)
    player._queue = LateQueue([Frame(rs.stream.depth, 0.0), Frame(rs.stream.color, 1.0)])
    player._player, player._pending = StoppedPlayer(), {}
    depth, color = player._next_pair()
    assert (depth.kind, color.kind) == (rs.stream.depth, rs.stream.color)
    with pytest.raises(DeviceError, match="holds no more frames"):  # and once they are all taken, it says so
        player._next_pair()
