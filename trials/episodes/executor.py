"""Probe and grasp execution on the device interfaces: one code path for the twin and the robot.

It turns the planner's probes and grasps into arm and gripper motions, and runs its own
contact stop (an asynchronous linear move, the detector polled at the sensor rate, ``stop()``),
as it must on a CB3. Every motion is checked against the workspace and speed limits first.
"""

from __future__ import annotations

import bisect
import math
import numpy as np
from scipy.spatial.transform import Rotation

from dagrd.probe_model import wrist_contact
from dagrd.types import ContactObservation, FingerGeometry, Grasp, GraspOutcome, HorizontalProbe, ProbeOutcome, VerticalProbe
from drivers.contact import ContactDetector
from drivers.interfaces import Arm, DeviceError, Gripper, MotionOutsideLimits
from drivers.ur5 import wrist_reach

from trials.limits import MotionLimits
from drivers.errors import InputError

CONTACT_POSITIONS = ("pad", "exact")
TRANSIT_MARGIN = 0.05  # transits pass this far above a remembered object taller than the clear height
FAST_MARGIN = 0.015  # m above the remembered top where a monitored descent begins
BACK_OFF = 0.01  # m the pad backs away from a lateral contact before rising
HOLD_SETTLE_S = 0.5  # longest wait for a moving grip to settle when judging a hold
FULLY_CLOSED_M = 0.003  # fingers closed this far have nothing between them


_TOOL_DOWN = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))  # built once: it is most of a pose's cost


def tcp_pose_for(x: float, y: float, z: float, closing_yaw: float) -> list[float]:
    """Top-down TCP pose (fingertip centre) whose closing axis (tool y) has world yaw ``closing_yaw``."""
    r = Rotation.from_euler("z", closing_yaw + math.pi / 2) * _TOOL_DOWN
    return [x, y, z, *r.as_rotvec()]


def transit_height(limits: MotionLimits, table_z: float, object_height: float | None) -> float:
    """The TCP height of every transit: the limits' clear height, or above a taller object."""
    top = -math.inf if object_height is None else object_height + TRANSIT_MARGIN
    return table_z + max(limits.clear_height, top)


def sample_time(sample) -> float:
    """When a stream sample was taken, on the host clock: an FSR line's by the board's clock
    where the driver knows it (a line read late keeps its time), else when it was read; a
    wrench frame's when it was read (an FT300 frame carries no time)."""
    if hasattr(sample, "t_host_s"):
        return sample.t_host_s if sample.t_sampled_s is None else sample.t_sampled_s
    return sample.t


def pose_at_sample(track, t: float) -> list[float]:
    """The TCP's pose at time ``t`` on a straight move, from its reads along the way (``track``:
    (time, pose) pairs in time order, the move's start first): interpolated in time between the
    two reads around ``t``, clamped to the first and the last. Between reads, not over the whole
    move: an arm that paused on the way (the virtual lab's plant, not scheduled on a busy
    machine) is not taken to have moved on. The orientation is the last read's: a monitored
    move does not turn the tool."""
    times = [tt for tt, _ in track]
    k = min(max(bisect.bisect_right(times, t), 1), len(track) - 1)
    (t0, p0), (t1, p1) = track[k - 1], track[k]
    u = 1.0 if t1 <= t0 else min(1.0, max(0.0, (t - t0) / (t1 - t0)))
    return [float(a + u * (b - a)) for a, b in zip(p0[:3], p1[:3])] + list(track[-1][1][3:])


class DeviceExecutor:
    """Implements the recovery loop's executor on an arm, a gripper and two signal streams."""

    def __init__(self, arm: Arm, gripper: Gripper, fsr, wrench, detector: ContactDetector | None = None, *,
                 finger: FingerGeometry | None = None, table_z: float = 0.0, limits: MotionLimits | None = None,
                 contact_position: str = "pad", object_height: float | None = None, sample_clock=None):
        """``object_height``: the remembered object's top above the table. A perturbation moves
        the object in the plane only, so nothing can be touched above it: descents run at
        transit speed to ``FAST_MARGIN`` above it and only the rest is a monitored probe.
        ``sample_clock``: the clock the streams stamp their samples on (the lab's host clock),
        where samples reach this loop after the arm has moved on; the contact's pose is then
        the TCP's at the sample's time (None: the twin, whose streams and arm are in step)."""
        if contact_position not in CONTACT_POSITIONS:
            raise InputError(f"contact_position: {contact_position!r} is not one of {CONTACT_POSITIONS}")
        if contact_position == "exact" and not hasattr(fsr, "exact_contact_point"):
            raise InputError(f"contact_position: {type(fsr).__name__} cannot report exact contact points "
                             "(only the twin can); use 'pad'")
        self.arm, self.gripper, self.fsr, self.wrench = arm, gripper, fsr, wrench
        self.detector = detector or ContactDetector()
        self.finger = finger or FingerGeometry()
        self.table_z = table_z
        self.limits = limits or MotionLimits()
        self.contact_position = contact_position
        self.object_height = object_height
        self.sample_clock = sample_clock
        self.on_phase = None  # the evaluator's hook: called with "lift" and "held" around each lift

    # ----- guarded motion --------------------------------------------------------------------
    def _check(self, pose, speed: float) -> None:
        x0, x1, y0, y1, z0, z1 = self.limits.workspace
        x, y, z = pose[:3]
        if not (x0 <= x <= x1 and y0 <= y <= y1 and z0 + self.table_z <= z <= z1 + self.table_z):
            raise MotionOutsideLimits(f"executor: TCP target ({x:.3f}, {y:.3f}, {z:.3f}) m is outside the "
                                      f"workspace {self.limits.workspace}")
        wrist = wrist_reach(x, y, z, self.finger.flange_to_tip)
        if wrist > self.limits.reach:
            raise MotionOutsideLimits(f"executor: TCP target ({x:.3f}, {y:.3f}, {z:.3f}) m is out of the UR5's reach "
                                      f"with this hand ({self.finger.flange_to_tip * 1000:.0f} mm flange to tip): "
                                      f"wrist 1 would be {wrist:.3f} m from the shoulder, at most {self.limits.reach} m")
        if not 0 < speed <= self.limits.max_speed:
            raise MotionOutsideLimits(f"executor: speed {speed} m/s exceeds the limit {self.limits.max_speed}")

    def _move(self, pose, speed: float) -> None:
        self._check(pose, speed)
        self.arm.move_linear(pose, speed, min(self.limits.accel, self.limits.max_accel))

    def _monitored(self, pose, speed: float, vertical: bool):
        """Move until the contact detector fires. Returns the event, the TCP pose at it, and
        (exact-contact model only) the exact contact point then."""
        self._check(pose, speed)
        stream = self.wrench if vertical else self.fsr
        stream.discard_pending()  # samples from the last moves would tare and trigger on the past
        if vertical:
            self.detector.tare(wrench=self._read(self.wrench))
        else:
            self.detector.tare(fsr=self._read(self.fsr))
        track = [(self.sample_clock(), self.arm.tcp_pose())] if self.sample_clock is not None else None
        self.arm.move_linear(pose, speed, min(self.limits.accel, self.limits.max_accel), wait=False)
        update = self.detector.update_wrench if vertical else self.detector.update_fsr
        events: list = []

        def stop(sample) -> bool:  # each sample to the detector, as long as the arm moves
            event = update(sample)
            if event is not None:
                events.append((event, sample))
                return True
            return not self.arm.is_moving()

        update_run = self.detector.update_wrench_run if vertical else self.detector.update_fsr_run

        def run(values, times, sample) -> int | None:
            """stop() over a run of samples the twin hands over at once (its coasted stretches:
            ``values`` what the detector reads, a row per sample; ``sample(i)`` makes one): the
            index of the one that stops, or None."""
            if not self.arm.is_moving():  # the first sample stops, as stop() has it
                stop(sample(0))
                return 0
            i, event = update_run(values, times)
            if event is not None:
                events.append((event, sample(i)))
            return i

        stop.run = run

        event, at, exact = None, None, None
        try:
            while self.arm.is_moving() and not events:
                stream.read_until(stop, 0.05)
                if track is not None:
                    track.append((self.sample_clock(), self.arm.tcp_pose()))
            if events:
                event, sample = events[0]
                at = self.arm.tcp_pose()
                if track is not None:
                    at = pose_at_sample(track + [(self.sample_clock(), at)], sample_time(sample))
                if not vertical and self.contact_position == "exact":
                    exact = self.fsr.exact_contact_point(int(event.source[-1]))
                self.arm.stop(self.limits.stop_decel)
            while self.arm.is_moving():
                stream.read(0.05)
        except BaseException:  # a stalled or lost stream, a dead script, Ctrl-C: an unwatched probe must not go on
            self._halt()
            raise
        return event, at or self.arm.tcp_pose(), exact

    def _halt(self) -> None:
        try:
            self.arm.stop(self.limits.stop_decel)
        except DeviceError:
            pass  # the failure that brought us here is the one to report

    READ_TRIES = 10  # of 0.5 s each

    @classmethod
    def _read(cls, stream):
        """The next sample, waiting up to ``READ_TRIES`` x 0.5 s. A device that went silent is
        the stream's to say (``StreamStalled`` after its stall limit of silence its reader
        watched); a read that times out only because this host did not run the reader (a busy
        machine) is no fault, and one 0.5 s deadline aborted episodes on a busy machine."""
        for _ in range(cls.READ_TRIES):
            sample = stream.read(0.5)
            if sample is not None:
                return sample
        raise DeviceError(f"executor: no sample from {getattr(stream, 'name', stream)} within "
                          f"{0.5 * cls.READ_TRIES:g} s")

    def _closing_yaw(self, yaw: float) -> float:
        """Of ``yaw`` and ``yaw + pi`` (the same for a symmetric gripper, and for a sweep either
        finger can lead), the one that leaves the last wrist joint nearest its centre: a Cartesian
        move turns the tool the short way, and always turning the same way would run the wrist
        into its joint limit after a few probes."""
        r = Rotation.from_rotvec(self.arm.tcp_pose()[3:]).as_matrix()
        now = math.atan2(r[1, 1], r[0, 1])
        q6 = self.arm.joint_positions()[5]
        best, best_cost = yaw, math.inf
        for cand in (yaw, yaw + math.pi):
            d = (cand - now + math.pi) % (2 * math.pi) - math.pi
            cost = abs(q6 - d) + 0.1 * abs(d)  # the tool turning +d about world z turns q6 by about -d
            if cost < best_cost:
                best, best_cost = cand, cost
        return best

    def _clear_z(self) -> float:
        return transit_height(self.limits, self.table_z, self.object_height)

    def _approach(self, x: float, y: float, z_from: float, z_to: float, yaw: float) -> float:
        """Move down at transit speed as far as nothing can be in the way; returns the height
        the monitored part starts from."""
        if self.object_height is None:
            return z_from
        z_fast = self.table_z + self.object_height + FAST_MARGIN
        if z_to < z_fast < z_from:
            self._move(tcp_pose_for(x, y, z_fast, yaw), self.limits.transit_speed)
            return z_fast
        return z_from

    def _retreat(self) -> None:
        p = self.arm.tcp_pose()
        self._move([p[0], p[1], self._clear_z(), *p[3:]], self.limits.transit_speed)

    # ----- probes ----------------------------------------------------------------------------
    def execute_probe(self, probe) -> ProbeOutcome:
        if isinstance(probe, HorizontalProbe):
            return self._sweep(probe)
        if isinstance(probe, VerticalProbe):
            return self._descend(probe)
        raise TypeError(f"executor: cannot execute a {type(probe).__name__}")

    def _sweep(self, probe: HorizontalProbe) -> ProbeOutcome:
        """The leading finger sweeps with its outer pad (closing axis along the sweep, gripper
        closed); either finger may lead, whichever needs less wrist rotation."""
        lim, f = self.limits, self.finger
        width = self.gripper.move(0.0, 0.15, 20.0).width_m
        d = probe.direction
        yaw = self._closing_yaw(probe.heading)
        lead = width / 2 + f.thickness / 2  # TCP to the sensing finger's centre
        s, e = np.asarray(probe.start) - lead * d, probe.end - lead * d
        self._move(tcp_pose_for(*s, self._clear_z(), yaw), lim.transit_speed)
        self._approach(*s, self._clear_z(), probe.z, yaw)
        event, _, _ = self._monitored(tcp_pose_for(*s, probe.z, yaw), lim.descend_speed, vertical=True)
        if event is not None:  # landed on something before the sweep began
            top = self.arm.tcp_pose()[2]
            self._retreat()
            return ProbeOutcome(True, 0.0, self._fingertip_contact(top, yaw, width, s), 0.0, "ft")
        event, at, exact = self._monitored(tcp_pose_for(*e, probe.z, yaw), lim.probe_speed, vertical=False)
        if event is not None:  # back off along the swept path first: rising, the pad would drag the object
            p = self.arm.tcp_pose()
            self._move([p[0] - BACK_OFF * d[0], p[1] - BACK_OFF * d[1], *p[2:]], lim.transit_speed)
        self._retreat()
        if event is None:
            return ProbeOutcome(False, probe.length, None, probe.length / lim.probe_speed, "fsr")
        travel = float(np.clip((np.asarray(at[:2]) - s) @ d, 0.0, probe.length))
        face = np.asarray(at[:2]) + (lead + f.thickness / 2) * d
        if exact is not None:
            obs = ContactObservation(np.asarray(exact, float)[None], 0.0, float(exact[2]), math.inf)
        else:
            # Anywhere on the pad: a disc of half its width around the pad's centre. (A segment
            # across the sweep at the face was tried: fewer probes, but lower task success for
            # PI and much lower lift for LGWS-A on the benchmark, so it is not used.)
            centre = [face[0], face[1], probe.z + f.pad_height / 2]
            obs = ContactObservation(np.array([centre]), f.pad_width / 2, probe.z, math.inf)
        return ProbeOutcome(True, travel, obs, travel / lim.probe_speed, event.source)

    def _fingertip_contact(self, z: float, yaw: float, width: float, centre) -> ContactObservation:
        """A wrist-FT contact: either fingertip may have touched, or the palm above them."""
        return wrist_contact(centre, yaw, width, z, self.finger)

    def _descend(self, probe: VerticalProbe) -> ProbeOutcome:
        outcome = self._descent(probe.grasp, probe.z_start)
        self._retreat()
        return outcome

    def _descent(self, g: Grasp, z_start: float, yaw: float | None = None) -> ProbeOutcome:
        """Open to the grasp's width above it, then descend to its height until the wrist feels
        a contact."""
        lim = self.limits
        width = self.gripper.move(min(g.width, self.finger.max_opening), 0.15, 20.0).width_m
        yaw = self._closing_yaw(g.yaw) if yaw is None else yaw
        self._move(tcp_pose_for(g.x, g.y, max(z_start, self._clear_z()), yaw), lim.transit_speed)
        self._move(tcp_pose_for(g.x, g.y, z_start, yaw), lim.transit_speed)
        self._approach(g.x, g.y, z_start, g.z, yaw)
        event, at, _ = self._monitored(tcp_pose_for(g.x, g.y, g.z, yaw), lim.descend_speed, vertical=True)
        length = z_start - g.z
        if event is None:
            return ProbeOutcome(False, length, None, length / lim.descend_speed, "ft")
        z = float(at[2])
        return ProbeOutcome(True, z_start - z, self._fingertip_contact(z, g.yaw, width, (g.x, g.y)),
                            (z_start - z) / lim.descend_speed, "ft")

    def _wait(self, seconds: float) -> None:
        """Let time pass by reading the wrench stream (real time on the robot, sim time in the twin)."""
        for _ in range(max(1, math.ceil(seconds * 100))):
            self.wrench.read(0.05)

    def _phase(self, name: str) -> None:
        """Tell the evaluator (``on_phase``) where a grasp's lift-and-hold window begins and ends."""
        if self.on_phase is not None:
            self.on_phase(name)

    def _holding(self) -> bool:
        """The gripper still holds the object after the hold time. A slipping grip shows the
        fingers moving for a moment (no object detected) and settles either on the object or
        fully closed, so a moving reading is read again until it settles (up to HOLD_SETTLE_S)."""
        for _ in range(round(HOLD_SETTLE_S / 0.05) + 1):
            state = self.gripper.state()
            if state.object_detected:
                return True
            if state.width_m <= FULLY_CLOSED_M:
                return False
            self._wait(0.05)
        return False

    # ----- grasps ----------------------------------------------------------------------------
    def _set_down(self, grasp: Grasp, yaw: float) -> None:
        """Lower a held object back to where it was grasped, watching the wrist: the object
        reaching the table (or anything else below it) stops the arm. Set down blind, a grip
        that had turned the object on its way up pressed the fingers into it (protective stops
        on the binoculars); an object that slipped out is not set down at all."""
        self._monitored(tcp_pose_for(grasp.x, grasp.y, grasp.z + 0.003, yaw), self.limits.descend_speed, vertical=True)

    def execute_grasp(self, grasp: Grasp) -> GraspOutcome:
        """Pre-grasp, descend (a vertical probe), close, lift 5 cm, judge the hold, set a held
        object down (guarded), release."""
        lim = self.limits
        yaw = self._closing_yaw(grasp.yaw)  # kept through descent, lift and set-down
        descent = self._descent(grasp, grasp.z + self.finger.approach_height, yaw)
        if descent.hit:
            self._retreat()
            return GraspOutcome(descent, False, False, descent.duration_s)
        closed = self.gripper.move(0.0, lim.grasp_speed, lim.grasp_force)
        held = False
        if closed.object_detected:
            self._phase("lift")
            self._move(tcp_pose_for(grasp.x, grasp.y, grasp.z + lim.lift_height, yaw), lim.descend_speed)
            self._wait(lim.hold_s)
            held = self._holding()
            self._phase("held")
            if held:
                self._set_down(grasp, yaw)
        self.gripper.move(min(grasp.width, self.finger.max_opening), 0.15, 20.0)
        self._retreat()
        return GraspOutcome(descent, closed.object_detected, held, descent.duration_s,
                            {"closed_width_m": round(closed.width_m, 5)})
