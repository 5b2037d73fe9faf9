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
