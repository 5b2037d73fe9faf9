"""The twin's MJCF, generated in code: a UR5 (CB3) from its published DH parameters with a
2F-140-like gripper on the flange, and a table. No downloaded assets.

The chain follows the DH convention: every link body's frame is DH frame i-1, its hinge turns
about that frame's z, and the next body sits at ``(a_i, 0, d_i)`` rotated by ``alpha_i`` about x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.ur5 import UR5_DH

UR5_LINK_MASS = (3.7, 8.393, 2.275, 1.219, 1.219, 0.1879)  # kg, from the UR5 URDF
UR5_JOINT_LIMIT = 2 * math.pi
# Elbow up, tool pointing down about 0.49 m in front of the base (+x), 0.29 m above it.
HOME_Q = (math.pi, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)


@dataclass(frozen=True)
class SceneConfig:
    table_z: float = 0.0  # table top height in the robot base frame
    table_centre: tuple[float, float] = (0.5, 0.0)
    table_size: tuple[float, float] = (0.8, 1.0)
    # The Robotiq 2F-140 hand as boxes (m), the same numbers as the planner's
    # ``dagrd.types.FingerGeometry`` (a test holds them equal; the layers keep the twin from
    # importing the method): finger thickness along the closing axis, pad width across it, FSR
    # pad height above the fingertip, full stroke, fingertip to palm, the palm box (across,
    # along the closing axis, height), and the coupling (the FT300) from palm to flange.
    finger_thickness: float = 0.012
    pad_width: float = 0.027
    pad_height: float = 0.040
    max_opening: float = 0.140
    finger_length: float = 0.078
    palm: tuple[float, float, float] = (0.075, 0.19, 0.1315)
    coupling: float = 0.0375
    timestep: float = 0.002
    # Step the arm kinematically while the gripper is clear of everything (see TwinSim).
    kinematic_free_space: bool = True
    finger_friction: float = 1.2
    gripper_force_n: float = 100.0


def _quat_rotx(a: float) -> str:
    return f"{math.cos(a / 2):.9f} {math.sin(a / 2):.9f} 0 0"


def _link_geom(d: float, a: float) -> str:
    """A capsule from the link frame's origin towards the next joint, for looks only."""
    if abs(a) > 1e-9:
        return f'<geom class="link" fromto="0 0 0 {a} 0 {d}" size="0.045"/>'
    if abs(d) > 1e-9:
        return f'<geom class="link" fromto="0 0 0 0 0 {d}" size="0.045"/>'
    return ""


def gripper_xml(cfg: SceneConfig) -> str:
    """Palm, two slide fingers with pads, fingertip and FSR-pad sites, the TCP site."""
    px, py, pz = cfg.palm
    palm_z = cfg.coupling + pz / 2
    tip_z = cfg.coupling + pz + cfg.finger_length  # fingertip distance from the flange
    half_open = cfg.max_opening / 2
    fingers = []
    for side, sign in (("a", 1.0), ("b", -1.0)):
        # Finger body origin at the inner pad face, fingertip level; slides along +-y (closing axis).
        fingers.append(f"""
        <body name="finger_{side}" pos="0 {sign * half_open:.5f} {tip_z:.5f}" gravcomp="1">
          <joint name="finger_{side}" class="finger" axis="0 {-sign:.0f} 0"/>
          <geom name="finger_{side}" class="finger" size="{cfg.pad_width / 2:.5f} {cfg.finger_thickness / 2:.5f} {cfg.finger_length / 2:.5f}"
                pos="0 {sign * cfg.finger_thickness / 2:.5f} {-cfg.finger_length / 2:.5f}"/>
          <site name="tip_{side}" pos="0 {sign * cfg.finger_thickness / 2:.5f} 0" size="0.003"/>
          <site name="fsr_{side}" type="box" pos="0 {sign * cfg.finger_thickness:.5f} {-cfg.pad_height / 2:.5f}"
                size="{cfg.pad_width / 2:.5f} 0.001 {cfg.pad_height / 2:.5f}" rgba="0.9 0.2 0.2 0.6"/>
        </body>""")
    return f"""
      <body name="gripper" pos="0 0 0" gravcomp="1">
        <site name="ft_sensor" pos="0 0 {cfg.coupling / 2:.5f}" size="0.005"/>
        <geom class="palm" type="cylinder" size="0.0375 {cfg.coupling / 2:.5f}" pos="0 0 {cfg.coupling / 2:.5f}"/>
        <geom name="palm" class="palm" size="{px / 2:.5f} {py / 2:.5f} {pz / 2:.5f}" pos="0 0 {palm_z:.5f}"/>
        <site name="tcp" pos="0 0 {tip_z:.5f}" size="0.004"/>{''.join(fingers)}
      </body>"""


def robot_xml(cfg: SceneConfig) -> str:
    """Links 1..6 (link j carries joint j in DH frame j-1), the flange, then the gripper."""
    d, a, alpha = UR5_DH[5]
    xml = f"""
      <body name="flange" pos="{a} 0 {d}" quat="{_quat_rotx(alpha)}" gravcomp="1">{gripper_xml(cfg)}
      </body>"""
    for j in range(6, 0, -1):
        d, a, alpha = UR5_DH[j - 2] if j >= 2 else (0.0, 0.0, 0.0)
        own_d, own_a, _ = UR5_DH[j - 1]
        xml = f"""
    <body name="link{j}" pos="{a} 0 {d}" quat="{_quat_rotx(alpha)}" gravcomp="1">
      <joint name="joint{j}" class="arm"/>
      <inertial pos="0 0 0" mass="{UR5_LINK_MASS[j - 1]}" diaginertia="0.01 0.01 0.01"/>
      {_link_geom(own_d, own_a)}{xml}
    </body>"""
    return xml


def scene_xml(cfg: SceneConfig | None = None, objects_xml: str = "", objects_qpos: str = "",
              assets_xml: str = "") -> str:
    """The whole scene; ``objects_qpos`` is the objects' free-joint qpos for the home key."""
    cfg = cfg or SceneConfig()
    tx, ty = cfg.table_centre
    sx, sy = cfg.table_size
    home_ctrl = " ".join(f"{q:.6f}" for q in HOME_Q) + " 0 0"
    home = f"{home_ctrl} {objects_qpos}".strip()
    return f"""<mujoco model="dagrd_twin">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.timestep}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <default>
    <default class="arm">
      <joint axis="0 0 1" range="{-UR5_JOINT_LIMIT} {UR5_JOINT_LIMIT}" damping="2" armature="0.1"/>
      <position kp="4000" kv="200" forcerange="-150 150"/>
    </default>
    <default class="link">
      <geom type="capsule" contype="0" conaffinity="0" rgba="0.6 0.65 0.7 1" mass="0" group="1"/>
    </default>
    <default class="palm">
      <geom type="box" rgba="0.15 0.15 0.15 1" mass="0.5" contype="1" conaffinity="1" group="1"/>
    </default>
    <default class="finger">
      <joint type="slide" range="0 {cfg.max_opening / 2:.4f}" damping="20" armature="0.05"/>
      <geom type="box" rgba="0.2 0.2 0.2 1" mass="0.08" friction="{cfg.finger_friction} 0.02 0.001"
            condim="4" solref="0.004 1" contype="1" conaffinity="1" group="1"/>
      <position kp="800" kv="40" forcerange="-{cfg.gripper_force_n} {cfg.gripper_force_n}"/>
    </default>
  </default>
  <asset>{assets_xml}</asset>
  <worldbody>
    <light pos="0.5 0 1.5" dir="0 0 -1" directional="true"/>
    <geom name="table" type="box" pos="{tx} {ty} {cfg.table_z - 0.02}" size="{sx / 2} {sy / 2} 0.02"
          rgba="0.75 0.7 0.6 1" friction="0.8 0.01 0.001"/>
    <body name="base" pos="0 0 {cfg.table_z}">
      <geom type="cylinder" size="0.075 0.04" pos="0 0 0.04" rgba="0.3 0.3 0.35 1" contype="0" conaffinity="0" group="1"/>
      {robot_xml(cfg)}
    </body>
    {objects_xml}
  </worldbody>
  <actuator>
    {''.join(f'<position name="joint{k}" class="arm" joint="joint{k}"/>' for k in range(1, 7))}
    <position name="finger_a" class="finger" joint="finger_a"/>
    <position name="finger_b" class="finger" joint="finger_b"/>
  </actuator>
  <sensor>
    <force name="wrist_force" site="ft_sensor"/>
    <torque name="wrist_torque" site="ft_sensor"/>
    <contact name="gripper_contacts" subtree1="gripper" data="found" num="1"/>
  </sensor>
  <keyframe>
    <key name="home" qpos="{home}" ctrl="{home_ctrl}"/>
  </keyframe>
</mujoco>
"""
