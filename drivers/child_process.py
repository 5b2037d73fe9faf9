"""A vendor library that can crash or freeze its process runs in a child of ours (ur_rtde's
client, librealsense's player): a fresh interpreter started with one end of a socket pair,
so that its crash ends only the child and the GIL it holds is only the child's."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from multiprocessing.connection import Connection


def package_root() -> str:
    """Where ``drivers`` is importable from, ahead of whatever PYTHONPATH the parent had."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])


def spawn(module: str, function: str) -> tuple[subprocess.Popen, Connection]:
    """Start ``module.function(fd)`` in a fresh interpreter; returns the process and our end of
    the connection (nothing of this process runs again in the child, threads included)."""
    mine, theirs = socket.socketpair()
    fd = theirs.detach()
    try:
        proc = subprocess.Popen([sys.executable, "-c", f"from {module} import {function}; {function}({fd})"],
                                pass_fds=[fd], env={**os.environ, "PYTHONPATH": package_root()})
    finally:
        os.close(fd)
    return proc, Connection(mine.detach())


def exit_cause(proc: subprocess.Popen, wait_s: float = 1.0) -> str:
    """How a child ended, in words ("killed by SIGSEGV"), or that only its pipe closed."""
    try:
        code = proc.wait(wait_s)
    except subprocess.TimeoutExpired:
        return "its pipe closed"
    return f"killed by {signal.Signals(-code).name}" if code < 0 else f"exited with {code}"
