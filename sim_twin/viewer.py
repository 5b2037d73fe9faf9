"""MuJoCo's passive viewer on a twin, when a display exists."""

from __future__ import annotations

import os

from .sim import TwinSim


def display_available() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


NO_DISPLAY = ("--viewer: no display found (neither DISPLAY nor WAYLAND_DISPLAY is set); "
              "running without the viewer")


def attach_viewer(sim: TwinSim, fps: float = 30.0):
    """Open the passive viewer and keep it in sync with simulated time; returns it, or None
    with the reason on stderr when there is no display."""
    import sys

    if not display_available():
        print(NO_DISPLAY, file=sys.stderr)
        return None
    import mujoco.viewer

    try:
        viewer = mujoco.viewer.launch_passive(sim.model, sim.data)
    except Exception as e:  # a display that refuses an OpenGL context
        print(f"--viewer: could not open MuJoCo's viewer ({e}); running without it", file=sys.stderr)
        return None
    sim.every(1.0 / fps, lambda: viewer.sync() if viewer.is_running() else None)
    sim.coast_moves = False  # a coasted move would jump on screen
    return viewer
