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


def _one_at_a_time(d: ContactDetector, rows, times, fsr_channels: bool):
    for i, (row, t) in enumerate(zip(rows, times)):
        e = d.update_fsr(fsr(t, *row)) if fsr_channels else d.update_wrench(Wrench(t, tuple(row), (0.0, 0.0, 0.0)))
        if e is not None:
            return i, e
    return None, None


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 200), st.integers(0, 200)), min_size=1, max_size=40),
       st.lists(st.tuples(st.integers(0, 200), st.integers(0, 200)), max_size=5))
def test_a_run_of_fsr_samples_gives_the_event_and_states_one_sample_at_a_time_gives(rows, before):
    """``update_fsr_run`` (the twin's coasted stretches) against ``update_fsr``: the same index,
    event and channel states afterwards, from any state the samples ``before`` leave."""
    th = ContactThresholds(fsr_trigger_counts=60, fsr_release_counts=30)
    a, b = ContactDetector(th), ContactDetector(th)
    for d in (a, b):
        d.tare(fsr(0, 40, 40))
        for k, row in enumerate(before):
            d.update_fsr(fsr(0.001 * k, *row))
    times = [0.01 + 0.002 * k for k in range(len(rows))]
    assert b.update_fsr_run(np.array(rows), times) == _one_at_a_time(a, rows, times, True)
    assert a._fsr_on == b._fsr_on


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-10, 10), min_size=1, max_size=40), st.lists(st.floats(-10, 10), max_size=5))
def test_a_run_of_wrench_samples_gives_the_event_and_state_one_sample_at_a_time_gives(fz, before):
    a, b = ContactDetector(), ContactDetector()
    for d in (a, b):
        d.tare(wrench=wrench(0, 0.5))
        for k, f in enumerate(before):
            d.update_wrench(wrench(0.001 * k, f))
    rows = [(0.0, 0.0, f) for f in fz]
    times = [0.01 * (k + 1) for k in range(len(rows))]
    assert b.update_wrench_run(np.array(rows), times) == _one_at_a_time(a, rows, times, False)
    assert a._fz_on == b._fz_on


def test_a_run_that_does_not_fit_the_tare_is_a_clear_error():
    d = ContactDetector()
    with pytest.raises(RuntimeError, match="tare"):
        d.update_fsr_run(np.zeros((3, 2)), [0, 1, 2])
    d.tare(fsr(0, 40, 40))
    with pytest.raises(ValueError, match="2 channels"):
        d.update_fsr_run(np.zeros((3, 3)), [0, 1, 2])
