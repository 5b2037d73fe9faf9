"""A monitored move coasts through the stretch its path is clear for (``TwinArm.monitor_window``)
and hands its stream's samples over on the way: the samples are the ones the steps would give,
the arm comes out where the steps would have it, and contacts happen as they did."""

import math

import numpy as np
import pytest

from drivers.contact import ContactDetector, ContactThresholds
from sim_twin.arm import TwinArm
from sim_twin.gripper import TwinGripper
from sim_twin.sensors import TwinFSR, TwinWrench
from sim_twin.sim import TwinSim

from test_twin_devices import BOX, top_down


def _rig(objects=((BOX, (0.55, 0.0, 0.0)),)):
    sim = TwinSim(objects=list(objects))
    arm, grip = TwinArm(sim), TwinGripper(sim)
    for dev in (arm, grip):
        dev.connect()
    grip.activate()
    fsr, ft = TwinFSR(sim, seed=4), TwinWrench(sim, seed=5)
    grip.move(0.0, 0.15, 20.0)
    return sim, arm, fsr, ft


def _monitor(sim, arm, stream, update, target, speed, coast=True, update_run=None):
    """The executor's monitored loop: every sample to the detector while the arm moves;
    ``coast`` False: the steps, sample by sample (as a viewer runs it). ``update_run``: the
    stop also takes runs of samples, as the executor's does (``seen`` then has the samples
    the stretches made: the one that stopped)."""
    seen, events = [], []
    sim.coast_moves = coast

    def stop(s):
        seen.append(s)
        e = update(s)
        if e is not None:
            events.append(e)
            return True
        return not arm.is_moving()

    def run(values, times, sample):
        assert arm.is_moving()
        i, e = update_run(values, times)
        if e is not None:
            seen.append(sample(i))
            events.append(e)
        return i

    if update_run is not None:
        stop.run = run

    arm.move_linear(target, speed, 0.5, wait=False)
    while arm.is_moving() and not events:
        stream.read_until(stop, 0.05)
    at = np.array(arm.tcp_pose())
    q = np.array(arm.joint_positions())
    if events:
        arm.stop(2.0)
    while arm.is_moving():
        stream.read(0.05)
    return seen, events, at, q


def _sweep(coast: bool, thresholds=None, y_end=0.05, runs=False):
    """Finger b leads along +y, 15 mm above the table, towards the box's -y face (y = -0.025)."""
    sim, arm, fsr, _ = _rig()
    arm.move_linear(top_down(0.55, -0.25, 0.015, math.pi / 2), 0.25, 1.0)
    det = ContactDetector(thresholds)
    det.tare(fsr=fsr.read())
    coasts = sim.coasts
    seen, events, at, q = _monitor(sim, arm, fsr, det.update_fsr, top_down(0.55, y_end, 0.015, math.pi / 2), 0.05,
                                   coast, det.update_fsr_run if runs else None)
    after = [fsr.read() for _ in range(3)]
    return sim, seen, events, at, q, sim.coasts - coasts, after


def test_a_sweep_coasts_to_the_object_and_touches_it_where_the_steps_do():
    sim_c, seen_c, ev_c, at_c, q_c, n_c, _ = _sweep(True)
    sim_s, seen_s, ev_s, at_s, q_s, n_s, _ = _sweep(False)
    assert n_c >= 1 and n_s == 0
    assert ev_c and ev_s and ev_c[0].source == ev_s[0].source
    # Every sample the detector saw is the stepped twin's: sequence, time and counts.
    assert [(s.seq, s.t_host_s, s.counts) for s in seen_c] == [(s.seq, s.t_host_s, s.counts) for s in seen_s]
    assert abs(ev_c[0].t - ev_s[0].t) < 1e-9
    assert np.abs(at_c[:3] - at_s[:3]).max() < 2e-5 and np.abs(q_c - q_s).max() < 1e-4


def test_a_coasted_sweep_that_misses_ends_where_the_stepped_one_does():
    """No object: the whole constant-speed stretch coasts; the ramp down is stepped."""
    ends = []
    for coast in (True, False):
        sim, arm, fsr, _ = _rig(objects=())
        arm.move_linear(top_down(0.50, -0.2, 0.05, 0.3), 0.25, 1.0)
        det = ContactDetector()
        det.tare(fsr=fsr.read())
        seen, events, _, _ = _monitor(sim, arm, fsr, det.update_fsr, top_down(0.50, 0.1, 0.05, 0.3), 0.05, coast)
        ends.append((seen, np.array(arm.tcp_pose()), np.array(arm.joint_positions()), sim.t, sim.coasts))
        assert not events
    (seen_c, p_c, q_c, t_c, n_c), (seen_s, p_s, q_s, t_s, n_s) = ends
    assert n_c > n_s and len(seen_c) == len(seen_s) > 2500  # 6 s at 500 Hz
    assert [s.counts for s in seen_c] == [s.counts for s in seen_s]
    assert t_c == t_s and np.abs(p_c[:3] - p_s[:3]).max() < 1e-5 and np.abs(q_c - q_s).max() < 1e-4


@pytest.mark.parametrize("trigger, coasted", [(11.0, True), (9.0, False)])
def test_a_detector_that_fires_in_a_stretch_stops_the_arm_at_that_sample(trigger, coasted):
    """Noise crossing a (deliberately low) trigger inside a handed-over stretch: the arm is
    stopped from the state the steps reach at that very sample: coasted there where the
    servo lag has settled (11 counts fires 1.9 s into the sweep), stepped there where it has
    not (9 counts: 50 ms in)."""
    low = ContactThresholds(fsr_trigger_counts=trigger, fsr_release_counts=4.0)
    _, seen_c, ev_c, at_c, q_c, n_c, _ = _sweep(True, low)
    _, seen_s, ev_s, at_s, q_s, _, _ = _sweep(False, low)
    assert (n_c == 1) == coasted and ev_c and ev_s
    assert [(s.seq, s.counts) for s in seen_c] == [(s.seq, s.counts) for s in seen_s]
    assert at_c[1] < -0.1  # far from the box: the noise fired it
    assert np.abs(at_c[:3] - at_s[:3]).max() < 2e-5 and np.abs(q_c - q_s).max() < 1e-4
    if not coasted:
        assert np.array_equal(at_c, at_s)  # the steps themselves


@pytest.mark.parametrize("trigger", [None, 11.0])
def test_a_stop_that_takes_runs_of_samples_gets_what_one_sample_at_a_time_gets(trigger):
    """The executor's stop judges a coasted stretch's samples as arrays (``stop.run``): the same
    event at the same sample (sequence, time, counts), the arm where it stops, and the stream
    after it (noise and sequence numbers) as with a call per sample; 11 counts fires on noise
    inside a stretch, so the run's unused samples are given back."""
    low = None if trigger is None else ContactThresholds(fsr_trigger_counts=trigger, fsr_release_counts=4.0)
    _, seen_r, ev_r, at_r, q_r, n_r, after_r = _sweep(True, low, runs=True)
    _, seen_1, ev_1, at_1, q_1, n_1, after_1 = _sweep(True, low)
    assert n_r == n_1 >= 1 and ev_r == ev_1 and len(ev_r) == 1
    assert len(seen_r) < len(seen_1) / 10  # the stretches made only the samples that stopped
    s_r, s_1 = seen_r[-1], seen_1[-1]
    assert (s_r.seq, s_r.t_host_s, s_r.counts) == (s_1.seq, s_1.t_host_s, s_1.counts)
    assert np.array_equal(at_r, at_1) and np.array_equal(q_r, q_1)
    assert [(s.seq, s.t_host_s, s.counts) for s in after_r] == [(s.seq, s.t_host_s, s.counts) for s in after_1]


def test_a_guarded_descent_coasts_onto_the_box_and_stops_where_the_steps_do():
    tops = []
    for coast in (True, False):
        sim, arm, _, ft = _rig()
        arm.move_linear(top_down(0.55, 0.0, 0.2, 0.0), 0.25, 1.0)
        det = ContactDetector()
        det.tare(wrench=ft.read())
        coasts = sim.coasts
        seen, events, at, _ = _monitor(sim, arm, ft, det.update_wrench, top_down(0.55, 0.0, 0.0, 0.0), 0.03, coast)
        tops.append((seen, events, at, sim.coasts - coasts))
    # The executor's stop, with runs of samples in the stretches: the same descent.
    sim, arm, _, ft = _rig()
    arm.move_linear(top_down(0.55, 0.0, 0.2, 0.0), 0.25, 1.0)
    det = ContactDetector()
    det.tare(wrench=ft.read())
    seen_r, ev_r, at_r, _ = _monitor(sim, arm, ft, det.update_wrench, top_down(0.55, 0.0, 0.0, 0.0), 0.03, True,
                                     det.update_wrench_run)
    (seen_c, ev_c, at_c, n_c), (seen_s, ev_s, at_s, n_s) = tops
    assert ev_r == ev_c and np.array_equal(at_r, at_c) and seen_r[-1] == seen_c[-1]
    assert n_c >= 1 and n_s == 0 and ev_c and ev_s
    assert [w.t for w in seen_c] == [w.t for w in seen_s]
    # The stretch's readings are the static one of where it starts: the moving hand's velocity
    # terms (2 mN here) are left out, against 150 mN of noise and a 3 N trigger.
    assert max(abs(a - b) for wc, ws in zip(seen_c, seen_s) for a, b in zip(wc.force, ws.force)) < 5e-3
    assert abs(at_c[2] - at_s[2]) < 2e-5 and at_c[2] > 0.035  # on the box's top (z = 0.04), not through it


def test_nothing_coasts_where_the_stream_cannot_make_its_samples():
    """A transport queue (the lab's latency) or the hand's inertia: the stretch is stepped."""
    from sim_twin.streams import Transport

    sim, arm, fsr, _ = _rig(objects=())
    lagged = TwinFSR(sim, transport=Transport(0.004, 0.016))
    heavy = TwinWrench(sim, inertia=True)
    for stream, update in ((lagged, ContactDetector().update_fsr), (heavy, ContactDetector().update_wrench)):
        arm.move_linear(top_down(0.50, -0.2, 0.05, 0.3), 0.25, 1.0)
        det = ContactDetector()
        det.tare(fsr=lagged.read(0.5), wrench=heavy.read(0.5))
        coasts = sim.coasts
        update = det.update_fsr if stream is lagged else det.update_wrench
        _monitor(sim, arm, stream, update, top_down(0.50, 0.1, 0.05, 0.3), 0.05)
        assert sim.coasts == coasts
