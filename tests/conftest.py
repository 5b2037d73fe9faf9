import math

import numpy as np
import pytest

from dagrd.oracle import GeometricOracle, memory_from_shape
from dagrd.shapes import SHAPES

_MEMORIES: dict = {}


def memory_for(name: str):
    """Visual memory of a synthetic shape at its nominal pose (cached: building it costs ~0.1 s)."""
    if name not in _MEMORIES:
        _MEMORIES[name] = memory_from_shape(SHAPES[name])
    return _MEMORIES[name]


def random_truth(memory, rng: np.random.Generator) -> np.ndarray:
    d = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(-1, 1) * math.radians(45)])
    return memory.nominal_pose + d


def oracle_for(name: str, truth, report: str = "exact") -> GeometricOracle:
    m = memory_for(name)
    return GeometricOracle(SHAPES[name], truth, m.table_z, m.finger, contact_report=report)


@pytest.fixture(params=sorted(SHAPES))
def shape_name(request):
    return request.param


_ADDRESSES = iter(range(1, 60000))


def fresh_loopback() -> str:
    """A loopback address of this test process's own (127.0.0.0/8 is all local on Linux), so
    emulated controllers with the standard ports never meet another run's or test's sockets."""
    import os

    n = next(_ADDRESSES)
    return f"127.{20 + os.getpid() % 200}.{n // 250}.{n % 250 + 2}"


@pytest.fixture
def loopback() -> str:
    return fresh_loopback()


# What a test module needs, read from what it uses, so that an engineer can run a fast subset
# by hand (`pytest -m "not slow"`, `-m "not subprocess and not pty"`); CI runs everything.
_NEEDS = {
    "pty": ("ArduinoEmulator", "FT300Emulator", "ModbusGripperServer", "NullModem", "emulated_backend",
            "emulated_lab_check", "VirtualLabProcess", "--backend\", \"emulated"),
    "subprocess": ("subprocess.", "ControllerProcess", "IsolatedUR5", "VirtualLabProcess", "emulated_backend",
                   "emulated_lab_check", "--backend\", \"emulated", "import ray", '"ray"'),
    "realtime": ("time.sleep", "time.monotonic", "threading.Timer"),
    "slow": ("emulated_backend", "emulated_lab_check", "VirtualLabProcess", "--backend\", \"emulated", "run_bench",
             "import ray", "contact_stop.py"),
}
_MODULE_NEEDS: dict = {}


def pytest_collection_modifyitems(config, items):
    import pathlib

    for item in items:
        path = pathlib.Path(str(item.fspath))
        if path not in _MODULE_NEEDS:
            text = path.read_text()
            _MODULE_NEEDS[path] = [m for m, words in _NEEDS.items() if any(w in text for w in words)]
        for mark in _MODULE_NEEDS[path]:
            item.add_marker(getattr(pytest.mark, mark))
