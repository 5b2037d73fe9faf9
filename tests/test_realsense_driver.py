"""The RealSense driver's lazy import and its errors (no camera is attached in CI)."""

import builtins
import sys

import pytest

from drivers.interfaces import DeviceError, NotConnectedError
from drivers.realsense import RealSenseCamera, load_pyrealsense2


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
