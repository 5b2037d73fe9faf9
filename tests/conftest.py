import os

# One BLAS thread per process: the xdist workers (and the virtual labs, controllers and CLI runs
# they start, which inherit this) already fill the cores, and OpenBLAS's pool of spinning threads
# on top of them cost the numpy-heavy tests a third of their time on two cores (76 s against 50 s
# for the objects, front-end and policy tests). Set before numpy is first imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import functools
import json
import math
from pathlib import Path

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


def controller_said(where) -> str:
    """The emulated controller's own account of how its control scripts ended, for a lab test's
    failure message: the watchdog's trips (the gap on its clock and on the wall's), program
    starts and stops, safety modes, its own pauses. ``where``: a closed virtual lab's directory
    (it left ``controller-events.jsonl``) or a running one's address."""
    from trials.lab.virtual import CONTROLLER_EVENTS

    kinds = ("watchdog", "program started", "program stopped", "safety mode", "emulator paused", "rtde client dropped")
    try:
        if isinstance(where, Path):
            events = [json.loads(line) for line in (where / CONTROLLER_EVENTS).read_text().splitlines()]
        else:
            from drivers.emulated.ur_process import ControlChannel

            channel = ControlChannel(where)
            try:
                events = channel.events()
            finally:
                channel.close()
    except (OSError, RuntimeError, ValueError) as e:
        return f"(no controller log: {e})"
    said = [{k: round(v, 3) if isinstance(v, float) else v for k, v in e.items()} for e in events if e["what"] in kinds]
    return "the controller logged: " + "; ".join(json.dumps(e) for e in said[-20:])


def pytest_xdist_auto_num_workers(config):
    """Two workers more than this process may use cores (``-n auto``): about 40 % of the suite's
    test time waits on wall clocks (the virtual labs' boards boot, their arms move at 4x real
    time, streams run at their rates, ur_rtde sleeps in its constructors), which the extra
    workers fill. On two cores, one quiet afternoon, warm: 228.6 s with three workers, 208.7 s
    with four, 203.5 s with five (earlier: 318 s with two, 256 s with three)."""
    return len(os.sched_getaffinity(0)) + 2


@pytest.fixture(params=sorted(SHAPES))
def shape_name(request):
    return request.param


_ADDRESSES = iter(range(1, 60000))


def fresh_loopback() -> str:
    """A loopback address of this test process's own (127.0.0.0/8 is all local on Linux), so
    emulated controllers with the standard ports never meet another run's or test's sockets."""
    n = next(_ADDRESSES)
    return f"127.{20 + os.getpid() % 200}.{n // 250}.{n % 250 + 2}"


@pytest.fixture
def loopback() -> str:
    return fresh_loopback()


# What a test needs, read from what it runs: its own source, its fixtures' and the module's
# functions and classes it names (and those they name), so that an engineer can run a fast subset
# by hand (`pytest -m "not realtime"`: the fake-time tests and the pure ones; `-m "not slow"`,
# `-m "not subprocess and not pty"`); CI runs everything.
_NEEDS = {
    "pty": ("ArduinoEmulator(", "FT300Emulator(", "ModbusGripperServer(", "NullModem(", "PtyDevice(", "EmulatedLab(",
            "emulated_backend", "emulated_lab_check", "VirtualLabProcess", "--backend\", \"emulated", "vlab"),
    "subprocess": ("subprocess.", "ControllerProcess", "IsolatedUR5", "VirtualLabProcess", "emulated_backend",
                   "emulated_lab_check", "--backend\", \"emulated", "import ray", '"ray"', "vlab"),
    "realtime": ("time.sleep", "time.monotonic", "threading.Timer", "ArduinoEmulator(", "FT300Emulator(",
                 "FakeController(", "ModbusGripperServer(", "EmulatedLab(", "ControllerProcess", "IsolatedUR5", "emulated_backend",
                 "emulated_lab_check", "VirtualLabProcess", "--backend\", \"emulated", "contact_stop.py", "vlab"),
    "slow": ("emulated_backend", "emulated_lab_check", "VirtualLabProcess", "--backend\", \"emulated", "run_bench",
             "import ray", "contact_stop.py", "vlab"),
}
_TEXT: dict = {}


@functools.cache
def _source(obj) -> str:
    """Once per function or class (each worker reads the markers of every test; the same
    fixtures and helpers came up 1,463 times, 1.3 s of each worker's collection)."""
    import inspect

    try:
        return inspect.getsource(obj)
    except (OSError, TypeError):
        return ""


def _what_it_runs(item) -> str:
    import inspect
    import re

    key = (item.module.__name__, item.originalname)
    if key not in _TEXT:
        texts = [_source(item.function)]
        for name in item.fixturenames:
            texts += [_source(fd.func) for fd in item._fixtureinfo.name2fixturedefs.get(name, ())]
        helpers = {n: o for n, o in vars(item.module).items()
                   if (inspect.isfunction(o) or inspect.isclass(o)) and o.__module__ == item.module.__name__}
        named, text = set(), "\n".join(texts)
        while new := {n for n in helpers if n not in named and re.search(rf"\b{n}\b", text)}:
            named |= new
            text += "\n".join(_source(helpers[n]) for n in new)
        _TEXT[key] = text
    return _TEXT[key]


# An emulator built on a FakeClock writes to a fake line on fake time: no pty, no wall clock.
_ON_FAKE_TIME = ("ArduinoEmulator(", "FakeController(")


def pytest_collection_modifyitems(config, items):
    for item in items:
        text = _what_it_runs(item)
        fake = "FakeClock" in text
        for mark, words in _NEEDS.items():
            if any(w in text for w in words if not (fake and w in _ON_FAKE_TIME)):
                item.add_marker(getattr(pytest.mark, mark))
    # The slow tests first: started last, one of them keeps one worker busy while the others idle.
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
