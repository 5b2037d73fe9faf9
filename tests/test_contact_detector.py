import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.contact import ContactDetector, ContactThresholds
from drivers.interfaces import FSRSample, Wrench


def fsr(t, *counts):
    return FSRSample(int(t * 1000), t, t, tuple(counts))


def wrench(t, fz):
    return Wrench(t, (0.0, 0.0, fz), (0.0, 0.0, 0.0))


def test_fsr_press_triggers_once_and_releases_with_hysteresis():
    d = ContactDetector(ContactThresholds(fsr_trigger_counts=60, fsr_release_counts=30))
    d.tare(fsr(0, 100, 120))
    assert d.update_fsr(fsr(0.01, 150, 120)) is None  # +50: below trigger
    ev = d.update_fsr(fsr(0.02, 165, 120))
    assert ev is not None and ev.source == "fsr0" and ev.kind == "lateral" and ev.value == 65
    assert d.update_fsr(fsr(0.03, 170, 120)) is None  # still pressed: no second event
    assert d.update_fsr(fsr(0.04, 140, 120)) is None and d.in_contact  # +40: above release
    assert d.update_fsr(fsr(0.05, 125, 120)) is None and not d.in_contact  # +25: released
    assert d.update_fsr(fsr(0.06, 161, 120)).t == 0.06  # a new press is a new event


@settings(max_examples=50)
@given(st.lists(st.floats(-25, 25), min_size=1, max_size=200))
def test_noise_below_trigger_never_fires(noise):
    d = ContactDetector()
    d.tare(fsr(0, 300, 300), wrench(0, -4.0))
    for k, n in enumerate(noise):
        assert d.update_fsr(fsr(k * 0.005, 300 + n, 300 - n)) is None
        assert d.update_wrench(wrench(k * 0.01, -4.0 + n / 20)) is None


def test_vertical_contact_from_fz_change_either_sign():
    d = ContactDetector(ContactThresholds(fz_trigger_n=3.0, fz_release_n=1.5))
    d.tare(wrench=wrench(0, -10.0))
    assert d.update_wrench(wrench(0.01, -12.5)) is None
    ev = d.update_wrench(wrench(0.02, -6.5))
    assert ev.kind == "vertical" and ev.source == "ft" and np.isclose(ev.value, 3.5)


def test_misuse_is_a_clear_error():
    with pytest.raises(RuntimeError, match="tare"):
        ContactDetector().update_fsr(fsr(0, 1, 2))
    d = ContactDetector()
    d.tare(fsr(0, 1, 2))
    with pytest.raises(ValueError, match="channels"):
        d.update_fsr(fsr(0, 1, 2, 3))
    with pytest.raises(ValueError, match="fsr_release_counts"):
        ContactThresholds(fsr_trigger_counts=10, fsr_release_counts=20)
