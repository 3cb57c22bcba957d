"""The robot entity: a differential-drive base with a forward RGB camera.

Built as its own MjSpec (body ``base``) and attached to the scene with a name
prefix.  The base moves on the floor plane through three joints (slide x, slide
y, hinge yaw), each driven by a velocity actuator with a bounded force, so walls
and furniture stop it through ordinary MuJoCo contacts instead of the robot
passing through them.  A unicycle command (v, omega) becomes joint velocity
targets (v cos yaw, v sin yaw, omega) at every physics substep (``joint_targets``).
"""
from __future__ import annotations

import math
import os

# Headless rendering: must be chosen before mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import mujoco  # noqa: E402
import numpy as np

RADIUS = 0.25            # m, base cylinder; the robot-radius-inflated grids of task-and-metrics.md use it
HEIGHT = 0.30            # m, base cylinder height
CLEARANCE = 0.01         # m between floor and base (the base never touches the floor)
MASS = 25.0              # kg
CAMERA_HEIGHT = 1.10     # m above the floor
CAMERA_FORWARD = 0.15    # m ahead of the base centre
HFOV_DEG = 90.0          # horizontal field of view (task-and-metrics.md)
V_MIN, V_MAX = -0.3, 1.2  # m/s (task-and-metrics.md)
OMEGA_MAX = 2.0          # rad/s
# Velocity servo: time constant MASS / KV_LINEAR = 0.05 s, so a command is reached
# within one control step (0.1 s); the force bound keeps contacts stiff enough.
KV_LINEAR = 500.0        # N s / m
FORCE_LINEAR = 400.0     # N
YAW_INERTIA = 0.5 * MASS * RADIUS ** 2
KV_YAW = YAW_INERTIA * 20.0
TORQUE_YAW = 60.0        # N m
JOINT_ARMATURE = 0.1
# time constants of the velocity response (mass or inertia with the armature over kv):
# a planner that rolls commands out should lag them by these (follow_planner)
SERVO_TAU_LINEAR = (MASS + JOINT_ARMATURE) / KV_LINEAR    # s
SERVO_TAU_YAW = (YAW_INERTIA + JOINT_ARMATURE) / KV_YAW   # s
GEOM_GROUP = 4           # not rendered (the camera never sees its own base) and not in rays
CONTYPE = 1              # collides with static geoms (contype 1) and people (contype 2)
CONAFFINITY = 3


def hfov_to_fovy(hfov_deg: float, width: int, height: int) -> float:
    """Vertical field of view (deg) that gives ``hfov_deg`` horizontally at width x height."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    return math.degrees(2.0 * math.atan(math.tan(math.radians(hfov_deg) / 2.0) * height / width))


def _camera_quat() -> list[float]:
    # columns: camera x, y, z axes in the base frame
    mat = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, mat.ravel())
    return q.tolist()


def build_robot(rgba=(0.15, 0.15, 0.18, 1.0)) -> mujoco.MjSpec:
    """MjSpec with body ``base`` (joints x, y, yaw; actuators vx, vy, wz; camera ``camera``)."""
    spec = mujoco.MjSpec()
    base = spec.worldbody.add_body(name="base")
    base.explicitinertial = True
    base.mass = MASS
    base.inertia = [YAW_INERTIA, YAW_INERTIA, YAW_INERTIA]
    for name, jtype, axis in (("x", mujoco.mjtJoint.mjJNT_SLIDE, (1, 0, 0)),
                              ("y", mujoco.mjtJoint.mjJNT_SLIDE, (0, 1, 0)),
                              ("yaw", mujoco.mjtJoint.mjJNT_HINGE, (0, 0, 1))):
        base.add_joint(name=name, type=jtype, axis=axis, armature=JOINT_ARMATURE, damping=0.0)
    base.add_geom(name="body", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[RADIUS, HEIGHT / 2, 0],
                  pos=[0, 0, CLEARANCE + HEIGHT / 2], rgba=list(rgba), group=GEOM_GROUP,
                  contype=CONTYPE, conaffinity=CONAFFINITY, condim=1)
    base.add_geom(name="mast", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.03, (CAMERA_HEIGHT - HEIGHT) / 2, 0],
                  pos=[CAMERA_FORWARD - 0.05, 0, HEIGHT + (CAMERA_HEIGHT - HEIGHT) / 2], rgba=list(rgba),
                  group=GEOM_GROUP, contype=0, conaffinity=0)
    # MuJoCo cameras look along their -z with +y up: x_cam = -y_base, y_cam = z_base.
    base.add_camera(name="camera", pos=[CAMERA_FORWARD, 0, CAMERA_HEIGHT], quat=_camera_quat(),
                    fovy=HFOV_DEG)
    for name, joint, kv, force in (("vx", "x", KV_LINEAR, FORCE_LINEAR), ("vy", "y", KV_LINEAR, FORCE_LINEAR),
                                   ("wz", "yaw", KV_YAW, TORQUE_YAW)):
        act = spec.add_actuator(name=name, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_velocity(kv=kv)
        act.forcelimited = True
        act.forcerange = [-force, force]
    return spec


def joint_targets(v: float, omega: float, yaw: float) -> np.ndarray:
    """(3,) velocity targets for the x, y, yaw joints from a unicycle command."""
    return np.array([v * math.cos(yaw), v * math.sin(yaw), omega])
