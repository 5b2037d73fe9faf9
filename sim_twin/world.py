"""One twin episode's world: the scene with an object at its nominal pose, the devices trial
code talks to, the hidden perturbation, and the evaluator, the only thing that reads truth."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from .arm import TwinArm
from .camera import DEFAULT_CAMERAS, CameraRealism, CameraSpec, TwinCamera
from .gripper import TwinGripper
from .objects import TwinObject
from .realism import Draw, ObjectDraw
from .scene import SceneConfig
from .sensors import FSRResponse, PadModel, TwinFSR, TwinWrench, WrenchNoise
from .streams import Transport
from .sim import TwinSim


@dataclass(frozen=True)
class TwinConfig:
    """``fsr_pads`` and ``wrench``, from a lab's calibration files (``calibrated``): its
    measured baselines and noise, which a realism draw then keeps (it draws the rest). A
    calibrated wrench bias is the whole reading at rest (``TwinWrench.read_at_rest_as``)."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    cameras: tuple[CameraSpec, ...] = DEFAULT_CAMERAS
    fsr: FSRResponse = field(default_factory=FSRResponse)
    wrench: WrenchNoise = field(default_factory=WrenchNoise)
    fsr_pads: tuple[PadModel, ...] | None = None
    calibrated: bool = False
    force_limit_n: float = 80.0  # protective stop above this gripper contact force
    settle_s: float = 0.3

    def pad_models(self, draw: Draw) -> tuple[PadModel, ...] | None:
        if draw.fsr is None:
            return self.fsr_pads
        r = self.fsr
        base = self.fsr_pads or (PadModel(r.f_scale_n, r.rest_counts, r.noise_counts),) * len(draw.fsr)
        return tuple(PadModel(b.f_scale_n * p.scale_factor,
                              b.rest_counts if self.calibrated else p.rest_counts,
                              b.noise_counts if self.calibrated else p.noise_counts,
                              p.drift_counts_per_s, p.relax_s) for b, p in zip(base, draw.fsr))

    def wrench_noise(self, draw: Draw) -> WrenchNoise:
        w, ft = self.wrench, draw.ft
        if ft is None:
            return w
        if self.calibrated:
            return replace(w, drift_force=ft.drift_force_n_per_s)
        return WrenchNoise(tuple(np.add(w.bias_force, ft.bias_force)), tuple(np.add(w.bias_torque, ft.bias_torque)),
                           ft.noise_force_n, ft.noise_torque_nm, ft.drift_force_n_per_s)


def sample_perturbation(rng: np.random.Generator, support_xy: float = 0.05,
                        support_yaw: float = math.radians(45)) -> tuple[float, float, float]:
    """Uniform over +-support_xy per axis and +-support_yaw."""
    return (float(rng.uniform(-support_xy, support_xy)), float(rng.uniform(-support_xy, support_xy)),
            float(rng.uniform(-support_yaw, support_yaw)))


class TwinEvaluator:
    """Ground truth, for scoring only: never hand this to a policy or an executor."""

    def __init__(self, world: "TwinWorld"):
        self._w = world

    def object_pose(self) -> tuple[float, float, float]:
        """The object body's (x, y, yaw) in the world."""
        d, b = self._w.sim.data, self._w.body
        q = d.xquat[b]
        return float(d.xpos[b][0]), float(d.xpos[b][1]), float(2 * math.atan2(q[3], q[0]))

    def object_height(self) -> float:
        return float(self._w.sim.data.xipos[self._w.body][2])  # centre of mass

    def up_z(self) -> float:
        """The z component of the object's vertical axis: 1 upright, 0 on its side."""
        return float(self._w.sim.data.xmat[self._w.body].reshape(3, 3)[2, 2])

    def on_table(self) -> bool:
        """Upright and resting within 1 cm of where it was placed, height-wise."""
        d, b = self._w.sim.data, self._w.body
        up = d.xmat[b].reshape(3, 3)[:, 2]
        return bool(up[2] > math.cos(math.radians(10)) and abs(self.object_height() - self._w.rest_height) < 0.01)


class TwinWorld:
    def __init__(self, obj: TwinObject, nominal=(0.5, 0.0, 0.0), cfg: TwinConfig | None = None, seed: int = 0,
                 realism: Draw | None = None):
        """``realism``: this episode's draw of a realism profile; it acts through the physics and
        the devices only."""
        self.cfg = cfg or TwinConfig()
        self.realism = r = realism or Draw()
        self.object = obj
        self.sim = TwinSim(self.cfg.scene, [(obj, tuple(nominal))])
        m = self.sim.model
        self.body = m.body(obj.name).id
        self._jnt = m.joint(obj.name)
        self.object_geoms = object_geoms = np.flatnonzero(m.geom_bodyid == self.body)  # the object's own geoms
        if r.object is not None:
            self._apply_object(r.object, object_geoms)
        self.arm = TwinArm(self.sim, force_limit_n=self.cfg.force_limit_n)
        g = r.gripper
        self.gripper = (TwinGripper(self.sim) if g is None else
                        TwinGripper(self.sim, vendor_ranges=(g.speed_range_m_s, g.force_range_n), force_gain=g.force_gain))
        lat = r.latency
        self.fsr = TwinFSR(self.sim, response=self.cfg.fsr, seed=seed, pads=self.cfg.pad_models(r),
                           transport=None if lat is None else Transport(lat.fsr_delay_s, lat.fsr_batch_s))
        self.wrench = TwinWrench(self.sim, noise=self.cfg.wrench_noise(r), seed=seed + 1, inertia=r.inertia,
                                 transport=None if lat is None else Transport(lat.ft_delay_s, lat.ft_batch_s))
        if self.cfg.calibrated:
            w = self.cfg.wrench
            self.wrench.read_at_rest_as(w.bias_force, w.bias_torque)
        self.cameras = [TwinCamera(self.sim, spec, seed=seed + 2 + k,
                                   realism=CameraRealism(r.cameras[k] if r.cameras else None, r.shape, object_geoms))
                        for k, spec in enumerate(self.cfg.cameras)]
        self.evaluator = TwinEvaluator(self)
        self.sim.advance(self.cfg.settle_s)
        self.rest_height = self.evaluator.object_height()
        adr = self._jnt.qposadr[0]
        self._rest_qpos = self.sim.data.qpos[adr:adr + 7].copy()

    def truthful_cameras(self) -> list[TwinCamera]:
        """The cameras as the nominal twin has them (exact registration, plain noise): for the
        evaluator, which needs to know where the capture placed the object, never for trial code."""
        cams = [TwinCamera(self.sim, spec, seed=10_000 + k) for k, spec in enumerate(self.cfg.cameras)]
        for c in cams:
            c.connect()
        return cams

    def _apply_object(self, o: ObjectDraw, geoms: np.ndarray) -> None:
        """The drawn material and mass. Priorities make each contact use the friction meant for
        it: the pads' on the object, the object's on the table (MuJoCo takes the larger of two
        geoms' frictions at equal priority)."""
        m = self.sim.model
        fingers = [m.geom(f"finger_{s}").id for s in "ab"]
        m.geom_friction[geoms, 0] = o.table_friction
        m.geom_priority[geoms] = 1
        m.geom_friction[fingers, 0] = o.pad_friction
        m.geom_priority[fingers] = 2
        m.body_mass[self.body] *= o.mass_factor
        m.body_inertia[self.body] *= o.mass_factor
        mujoco.mj_setConst(m, self.sim.data)
        self.sim.reset()

    def reset_object(self) -> None:
        """Put the object back where it settled at the start (an operator placing it again)."""
        d = self.sim.data
        adr, vadr = self._jnt.qposadr[0], self._jnt.dofadr[0]
        d.qpos[adr:adr + 7] = self._rest_qpos
        d.qvel[vadr:vadr + 6] = 0.0
        mujoco.mj_forward(self.sim.model, d)
        self.sim.advance(self.cfg.settle_s)

    def devices(self):
        return [self.arm, self.gripper, *self.cameras]

    def perturb(self, dx: float, dy: float, dyaw: float, pivot_xy=None) -> None:
        """The hidden displacement: rotate by dyaw about ``pivot_xy`` (default the body origin),
        then translate by (dx, dy); the object is set down and left to settle."""
        d, m = self.sim.data, self.sim.model
        adr, vadr = self._jnt.qposadr[0], self._jnt.dofadr[0]
        pos = d.qpos[adr:adr + 3].copy()
        piv = pos[:2] if pivot_xy is None else np.asarray(pivot_xy, float)
        c, s = math.cos(dyaw), math.sin(dyaw)
        rel = pos[:2] - piv
        pos[:2] = piv + [c * rel[0] - s * rel[1] + dx, s * rel[0] + c * rel[1] + dy]
        quat = np.zeros(4)
        mujoco.mju_mulQuat(quat, np.array([math.cos(dyaw / 2), 0, 0, math.sin(dyaw / 2)]), d.qpos[adr + 3:adr + 7])
        d.qpos[adr:adr + 3] = pos
        d.qpos[adr + 3:adr + 7] = quat
        d.qvel[vadr:vadr + 6] = 0.0
        mujoco.mj_forward(m, d)
        self.sim.advance(self.cfg.settle_s)
