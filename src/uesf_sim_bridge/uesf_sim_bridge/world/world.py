"""The UESF world: one MuJoCo model per episode (apartment + robot + people).

Each entity builds its own MjSpec (``build_apartment_spec`` here, ``robot.build_robot``,
``people.build_avatar``); the scene attaches them with name prefixes
(``apartment/``, ``robot/``, ``person<i>/``) and compiles once.  Every index is
looked up by name after compiling.

Geom groups (used by rendering and rays):
  0 walls, floors, ceiling   1 furniture (visual)   2 people
  3 furniture collision boxes (hidden)               4 robot (hidden)
Collision bits: static geoms contype 1, people contype 2, robot conaffinity 3 (so
the robot touches both; nothing else collides with anything).

``step(v, omega)`` = one 0.1 s control step: people move (mocap bodies, limbs
swung by re-posing their geoms), then the robot's physics runs for several
substeps with its velocity servos targeting the unicycle command.

One module (~550 lines) on purpose: nearly all of it is the one ``World`` class,
whose methods are the world's whole API (step, poses, forecasts, contacts,
line of sight, rendering) over one compiled model and its name-looked-up
indices; the entities' own builders are apart (``robot``, ``people.avatar``,
``furniture``), the apartment's static body stays here beside its only user.
"""
from __future__ import annotations

import atexit
import copy
import math
import os
import weakref
from dataclasses import dataclass

# Headless rendering: must be chosen before mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import mujoco  # noqa: E402
import numpy as np

from uesf_policy_node.controller import clamp_command

from . import robot as robot_mod
from .gl import make_renderer
from .layout import WALL_HEIGHT, Apartment
from .people import SPEED_RANGE, Avatar, PeopleForecast, PersonAttributes, Walker, build_avatar

DT = 0.1                    # s, control step (task-and-metrics.md: 10 Hz)
PHYSICS_TIMESTEP = 0.01     # s; 10 substeps per control step keep contacts stable
GRID_RESOLUTION = 0.1       # m, occupancy grids of the world
PEOPLE_CLEARANCE = 0.3      # m, people's routes keep this far from walls and furniture
DEFAULT_IMAGE_SIZE = (128, 128)   # (H, W), the tiny policy's input
MAX_RENDER_SIZE = (480, 640)      # (H, W) the offscreen buffer is allocated for
RAY_GROUPS = np.array([1, 1, 0, 0, 0, 0], dtype=np.uint8)   # walls/floors + furniture visuals
RENDER_GROUPS = (1, 1, 1, 0, 0, 0)  # what the camera sees
CEILING_RGB = (0.92, 0.92, 0.9)
# Sphere/capsule tessellation: software rendering pays per triangle; 12 slices look fine
# at 128 px (MuJoCo's default is 28 x 16).
RENDER_SLICES, RENDER_STACKS = 12, 8


@dataclass
class PersonSpec:
    """One person of an episode: appearance, first route (world x, y waypoints; the
    person starts at route[0]), walking speed (m/s) and the seed of their pauses."""
    attributes: PersonAttributes
    route: list
    speed: float
    pause_seed: int

    def __post_init__(self):
        if not isinstance(self.attributes, PersonAttributes):
            raise TypeError("PersonSpec.attributes must be a PersonAttributes "
                            "(use PersonAttributes.from_dict on JSON)")
        pts = np.asarray(self.route, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 1:
            raise ValueError(f"PersonSpec.route must be a list of (x, y) points, got shape {pts.shape}")
        if int(self.pause_seed) != self.pause_seed or self.pause_seed < 0:
            raise ValueError(f"PersonSpec.pause_seed must be a non-negative integer, got {self.pause_seed}")
        lo, hi = SPEED_RANGE
        if not lo - 1e-9 <= float(self.speed) <= hi + 1e-9:
            raise ValueError(f"PersonSpec.speed must be in [{lo}, {hi}] m/s (task-and-metrics.md), got {self.speed}")


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def build_apartment_spec(apt: Apartment) -> mujoco.MjSpec:
    """Static scene as an MjSpec: body 'apartment' (no joints: welded to the world)
    with floors (textured per room), walls, ceiling, furniture visuals and collision boxes."""
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="apartment")
    plane, box, cyl, sph = (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_BOX,
                            mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_SPHERE)
    builtin = {"checker": mujoco.mjtBuiltin.mjBUILTIN_CHECKER, "gradient": mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
               "flat": mujoco.mjtBuiltin.mjBUILTIN_FLAT}
    for room in apt.rooms:
        st = room.floor
        spec.add_texture(name=f"floor{room.index}", type=mujoco.mjtTexture.mjTEXTURE_2D,
                         builtin=builtin[st.texture], rgb1=list(st.rgb1), rgb2=list(st.rgb2),
                         width=64, height=64)
        mat = spec.add_material(name=f"floor{room.index}", texrepeat=[st.repeat, st.repeat], texuniform=True)
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"floor{room.index}"
        x0, y0, x1, y1 = room.rect
        body.add_geom(name=f"floor{room.index}", type=plane, pos=[(x0 + x1) / 2, (y0 + y1) / 2, 0],
                      size=[(x1 - x0) / 2, (y1 - y0) / 2, 1.0], material=f"floor{room.index}",
                      group=0, contype=0, conaffinity=0)
    bx0, by0, bx1, by1 = apt.bounds
    body.add_geom(name="ceiling", type=box, pos=[(bx0 + bx1) / 2, (by0 + by1) / 2, WALL_HEIGHT + 0.01],
                  size=[(bx1 - bx0) / 2, (by1 - by0) / 2, 0.01], rgba=[*CEILING_RGB, 1],
                  group=0, contype=0, conaffinity=0)
    for i, w in enumerate(apt.walls):
        x0, y0, x1, y1 = w.rect
        body.add_geom(name=f"wall{i}", type=box, pos=[(x0 + x1) / 2, (y0 + y1) / 2, w.height / 2],
                      size=[(x1 - x0) / 2, (y1 - y0) / 2, w.height / 2], rgba=[*apt.wall_rgb, 1],
                      group=0, contype=1, conaffinity=0, condim=1)
    for i, f in enumerate(apt.furniture):
        for j, p in enumerate(f.parts):
            gtype = {"box": box, "cylinder": cyl, "sphere": sph}[p.shape]
            body.add_geom(name=f"f{i}_{f.kind.replace(' ', '_')}_{j}", type=gtype, pos=list(p.pos),
                          size=list(p.size), quat=_yaw_quat(p.yaw), rgba=list(p.rgba),
                          group=1, contype=0, conaffinity=0)
        if f.solid:
            x0, y0, x1, y1 = f.footprint
            body.add_geom(name=f"f{i}_collider", type=box, pos=[(x0 + x1) / 2, (y0 + y1) / 2, f.height / 2],
                          size=[(x1 - x0) / 2, (y1 - y0) / 2, f.height / 2], rgba=[1, 0, 1, 0.3],
                          group=3, contype=1, conaffinity=0, condim=1)
    return spec


def _check_arguments(people, robot_start, image_size, seed) -> tuple[int, int]:
    """Reject bad World arguments with a message that says what is expected; returns the
    image size as (H, W) ints."""
    h, w = int(image_size[0]), int(image_size[1])
    if h <= 0 or w <= 0 or h > MAX_RENDER_SIZE[0] * 2 or w > MAX_RENDER_SIZE[1] * 2:
        raise ValueError(f"image_size (H, W) must be positive and at most twice {MAX_RENDER_SIZE}, "
                         f"got {image_size}")
    if len(robot_start) != 3 or not all(math.isfinite(float(v)) for v in robot_start):
        raise ValueError(f"robot_start must be finite (x, y, yaw), got {robot_start}")
    for p in people:
        if not isinstance(p, PersonSpec):
            raise TypeError(f"people must be PersonSpec instances, got {type(p).__name__}")
    if int(seed) < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed}")
    return (h, w)


def _scene_spec(name: str, image_size: tuple[int, int]) -> mujoco.MjSpec:
    """An empty scene with the world's physics options and visual settings; the offscreen
    buffer holds MAX_RENDER_SIZE, or the image size where that is larger."""
    h, w = image_size
    spec = mujoco.MjSpec()
    spec.modelname = name
    spec.option.timestep = PHYSICS_TIMESTEP
    spec.option.gravity = [0.0, 0.0, 0.0]     # planar robot, kinematic people
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    vis = spec.visual
    vis.quality.shadowsize = 0                # shadows and multisampling cost ~50x in
    vis.quality.offsamples = 0                # software rendering
    vis.quality.numslices = RENDER_SLICES
    vis.quality.numstacks = RENDER_STACKS
    vis.quality.numquads = 1
    vis.global_.offheight = max(MAX_RENDER_SIZE[0], h)
    vis.global_.offwidth = max(MAX_RENDER_SIZE[1], w)
    vis.headlight.ambient = [0.45, 0.45, 0.45]
    vis.headlight.diffuse = [0.35, 0.35, 0.35]
    vis.headlight.specular = [0.0, 0.0, 0.0]
    vis.map.znear = 0.02
    return spec


# Two directional lights from different sides (no shadows: see _scene_spec).
SUN_DIRECTIONS = ([0.3, 0.2, -1.0], [-0.4, -0.3, -0.8])


def _add_lights(spec: mujoco.MjSpec) -> None:
    for k, d in enumerate(SUN_DIRECTIONS):
        spec.worldbody.add_light(name=f"sun{k}", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                                 dir=d, diffuse=[0.45, 0.45, 0.43], specular=[0.05, 0.05, 0.05],
                                 castshadow=False, pos=[0, 0, 4])


# Scene effects the camera renders without: shadows and the rest cost about 50x in software rendering.
CAMERA_FLAGS_OFF = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                    mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_FOG, mujoco.mjtRndFlag.mjRND_HAZE)

# Worlds holding GL contexts; closed at exit before mujoco's EGL display is terminated
# (atexit runs handlers last-registered first, and ours is registered after the first
# context exists), which avoids EGL_NOT_INITIALIZED noise at interpreter shutdown.
_LIVE_RENDERING_WORLDS: "weakref.WeakSet[World]" = weakref.WeakSet()
_EXIT_HOOK = []


def _close_all_worlds() -> None:
    for w in list(_LIVE_RENDERING_WORLDS):
        w.close()


def _register_exit_close() -> None:
    if not _EXIT_HOOK:
        atexit.register(_close_all_worlds)
        _EXIT_HOOK.append(True)


class World:
    """One episode's simulation.  See the module docstring and docs/world.md."""

    dt = DT

    def __init__(self, apt: Apartment, people: list[PersonSpec], robot_start=(0.0, 0.0, 0.0),
                 image_size=DEFAULT_IMAGE_SIZE, seed: int = 0, people_step_aside: bool = True):
        self.image_size = _check_arguments(people, robot_start, image_size, seed)
        self.apartment = apt
        self.people_specs = list(people)
        # Kept for the contract; pauses and later routes come from each PersonSpec.pause_seed
        # (mixing this seed in would change every episode's dynamics: see docs/world.md).
        self.seed = int(seed)
        # People step aside for the robot (people.AVOID_RANGE); False: they walk their routes
        # whatever the robot does (contact tests).
        self.people_step_aside = bool(people_step_aside)
        self._grids: dict[float, object] = {}

        self.spec = self._build_spec()
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self._look_up_indices()
        self._make_walkers()
        self._reset_state(robot_start)

    # ------------------------------------------------------------------ construction steps
    def _build_spec(self) -> mujoco.MjSpec:
        """The scene's MjSpec: options and visual settings, lights, then the apartment, the
        robot and one avatar per person attached under their name prefixes."""
        spec = _scene_spec(f"uesf_apartment_{self.apartment.seed}", self.image_size)
        _add_lights(spec)
        spec.worldbody.add_frame().attach_body(build_apartment_spec(self.apartment).body("apartment"),
                                               "apartment/", "")
        spec.worldbody.add_frame().attach_body(robot_mod.build_robot().body("base"), "robot/", "")
        self._avatars: list[Avatar] = []
        for i, p in enumerate(self.people_specs):
            av = build_avatar(p.attributes)
            self._avatars.append(av)
            spec.worldbody.add_frame().attach_body(av.spec.body("root"), f"person{i}/", "")
        return spec

    def _look_up_indices(self) -> None:
        """Every index the world uses, looked up by name in the compiled model."""
        m = self.model
        n = len(self.people_specs)
        self._jnt_qpos = np.array([m.joint(f"robot/{j}").qposadr[0] for j in ("x", "y", "yaw")])
        self._jnt_dof = np.array([m.joint(f"robot/{j}").dofadr[0] for j in ("x", "y", "yaw")])
        self._act = np.array([m.actuator(f"robot/{a}").id for a in ("vx", "vy", "wz")])
        self._cam = m.camera("robot/camera").id
        self._robot_body = m.body("robot/base").id
        self._robot_geoms = {m.geom("robot/body").id}
        self._mocap = np.array([m.body_mocapid[m.body(f"person{i}/root").id] for i in range(n)], dtype=int)
        self._geom_person = np.full(m.ngeom, -1, dtype=np.int64)   # geom id -> person index
        for i in range(n):
            bid = m.body(f"person{i}/root").id
            self._geom_person[m.geom_bodyid == bid] = i
        limb_ids, pivots, offsets, signs, kinds, owner = [], [], [], [], [], []
        for i, av in enumerate(self._avatars):
            for limb in av.limbs:
                limb_ids.append(m.geom(f"person{i}/{limb.geom}").id)
                pivots.append(limb.pivot)
                offsets.append(limb.offset)
                signs.append(limb.sign)
                kinds.append(limb.kind)
                owner.append(i)
        self._limb_ids = np.array(limb_ids, dtype=np.int64)       # (K,)
        self._limb_pivot = np.array(pivots).reshape(-1, 3)        # (K, 3) root frame
        self._limb_offset = np.array(offsets).reshape(-1, 3)      # (K, 3)
        self._limb_sign = np.array(signs)                         # (K,)
        self._limb_is_leg = np.array([k == "leg" for k in kinds], dtype=bool)
        self._limb_owner = np.array(owner, dtype=np.int64)

    def _make_walkers(self) -> None:
        """One Walker per person.  They hold only a weak reference back, so a World is
        freed, with its GL contexts, as soon as the last reference to it goes."""
        wself = weakref.ref(self)

        def replan(rng, xy):
            world = wself()
            return world._replan(rng, xy) if world is not None else np.array([xy, xy])

        def free_at(points):
            world = wself()
            return np.ones(len(points), dtype=bool) if world is None else \
                world.occupancy(PEOPLE_CLEARANCE).free_at(points)

        self._walkers = [Walker(p.route, p.speed, p.pause_seed, replan=replan, height=av.height,
                                free_at=free_at if self.people_step_aside else None)
                         for p, av in zip(self.people_specs, self._avatars)]
        self._torso_z = np.array([av.torso_height for av in self._avatars])

    def _reset_state(self, robot_start) -> None:
        """Step 0: the robot at ``robot_start``, people at their routes' first points, no
        contacts, no command, no renderer yet."""
        x, y, yaw = (float(v) for v in robot_start)
        self.data.qpos[self._jnt_qpos] = [x, y, yaw]
        self._apply_people()
        mujoco.mj_forward(self.model, self.data)
        self.step_count = 0
        self._contacts: set[int] = set()
        self._last_cmd = (0.0, 0.0)
        self.robot_path = [(x, y)]          # robot x, y after every step (index 0 = start)
        self.path_length = 0.0              # m driven so far
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._vopt = mujoco.MjvOption()
        for g in range(6):
            self._vopt.geomgroup[g] = RENDER_GROUPS[g]
        self._ray_geomid = np.zeros(1, dtype=np.int32)

    # ------------------------------------------------------------------ grids / routes
    def occupancy(self, inflate: float):
        """The apartment's occupancy grid at GRID_RESOLUTION inflated by ``inflate`` (cached)."""
        key = round(float(inflate), 4)
        if key not in self._grids:
            self._grids[key] = self.apartment.occupancy(GRID_RESOLUTION, key)
        return self._grids[key]

    @property
    def robot_grid(self):
        """Occupancy inflated by the robot radius (planning, geodesic distances, SPL)."""
        return self.occupancy(robot_mod.RADIUS)

    def _replan(self, rng: np.random.Generator, xy) -> np.ndarray:
        """A new route for a walker: shortest path to a random point in another room."""
        grid = self.occupancy(PEOPLE_CLEARANCE)
        here = self.apartment.room_at(float(xy[0]), float(xy[1]))
        rooms = [r for r in self.apartment.rooms if r is not here] or self.apartment.rooms
        for _ in range(5):
            room = rooms[int(rng.integers(len(rooms)))]
            try:
                goal = grid.random_free_point(rng, room)
            except ValueError:
                continue
            path = grid.shortest_path(xy, goal, method="astar")   # one query: no full field
            if len(path) >= 2:
                return path
        return np.array([xy, xy])

    # ------------------------------------------------------------------ stepping
    @property
    def time(self) -> float:
        return self.step_count * DT

    def step(self, v: float, omega: float) -> None:
        """Advance one control step (0.1 s) with the command clamped to the spec limits
        (a non-finite command is a stop)."""
        v, omega = clamp_command(v, omega, robot_mod.V_MAX, robot_mod.OMEGA_MAX, robot_mod.V_MIN)
        self._last_cmd = (v, omega)
        robot_xy = self.robot_pose()[:2]
        for w in self._walkers:           # people step aside for the robot where it is now
            w.step(DT, robot_xy)
        self._apply_people()
        m, d = self.model, self.data
        contacts: set[int] = set()
        n_sub = int(round(DT / m.opt.timestep))
        for _ in range(n_sub):
            d.ctrl[self._act] = robot_mod.joint_targets(v, omega, d.qpos[self._jnt_qpos[2]])
            mujoco.mj_step(m, d)
            if d.ncon:
                contacts |= self._people_touching()
        self._contacts = contacts
        self.step_count += 1
        x, y = float(d.qpos[self._jnt_qpos[0]]), float(d.qpos[self._jnt_qpos[1]])
        self.path_length += math.hypot(x - self.robot_path[-1][0], y - self.robot_path[-1][1])
        self.robot_path.append((x, y))

    def _people_touching(self) -> set[int]:
        d = self.data
        pairs = d.contact.geom[: d.ncon]                      # (ncon, 2) geom ids
        robot_g = self.model.geom_bodyid[pairs] == self._robot_body   # (ncon, 2)
        pers = self._geom_person[pairs]                       # (ncon, 2)
        hit = (robot_g[:, 0] & (pers[:, 1] >= 0)) | (robot_g[:, 1] & (pers[:, 0] >= 0))
        if not hit.any():
            return set()
        return {int(i) for i in np.maximum(pers[hit, 0], pers[hit, 1])}

    def _apply_people(self) -> None:
        if not self._walkers:
            return
        d, m = self.data, self.model
        for i, w in enumerate(self._walkers):
            d.mocap_pos[self._mocap[i]] = (w.xy[0], w.xy[1], 0.0)
            d.mocap_quat[self._mocap[i]] = _yaw_quat(w.yaw)
        if len(self._limb_ids):
            leg = np.array([w.swing("leg") for w in self._walkers])     # (N,)
            arm = np.array([w.swing("arm") for w in self._walkers])
            phi = np.where(self._limb_is_leg, leg[self._limb_owner], arm[self._limb_owner]) * self._limb_sign
            c, s = np.cos(phi), np.sin(phi)
            o = self._limb_offset
            # rotation about the lateral (y) axis: a positive angle swings the limb forward (+x)
            rx = c * o[:, 0] - s * o[:, 2]
            rz = s * o[:, 0] + c * o[:, 2]
            m.geom_pos[self._limb_ids] = self._limb_pivot + np.stack([rx, o[:, 1], rz], axis=1)
            half = -0.5 * phi
            m.geom_quat[self._limb_ids] = np.stack([np.cos(half), np.zeros_like(half), np.sin(half),
                                                    np.zeros_like(half)], axis=1)

    # ------------------------------------------------------------------ state
    def robot_pose(self) -> tuple[float, float, float]:
        x, y, yaw = self.data.qpos[self._jnt_qpos]
        return (float(x), float(y), float((yaw + math.pi) % (2 * math.pi) - math.pi))

    def robot_velocity(self) -> tuple[float, float]:
        """(forward speed m/s, yaw rate rad/s) measured from the joints."""
        vx, vy, wz = self.data.qvel[self._jnt_dof]
        yaw = self.data.qpos[self._jnt_qpos[2]]
        return (float(vx * math.cos(yaw) + vy * math.sin(yaw)), float(wz))

    @property
    def last_command(self) -> tuple[float, float]:
        return self._last_cmd

    def people_poses(self) -> np.ndarray:
        """(N, 3) x, y, yaw of every person; index 0 is the target."""
        return np.array([(w.xy[0], w.xy[1], w.yaw) for w in self._walkers]).reshape(-1, 3)

    def torso_points(self) -> np.ndarray:
        """(N, 3) xyz of every person's torso centre (the point 'facing' looks at)."""
        p = self.people_poses()
        return np.column_stack([p[:, 0], p[:, 1], self._torso_z]) if len(p) else np.zeros((0, 3))

    def people_moving(self) -> np.ndarray:
        """(N,) bool: walked during the last step (False while pausing)."""
        return np.array([w.moving for w in self._walkers], dtype=bool)

    def remaining_routes(self) -> list[np.ndarray]:
        """Privileged (for the expert): per person, (K, 2) the current position followed by
        the waypoints still ahead on its current route.  The next route is drawn only when
        this one ends, so it is not known in advance."""
        return [np.vstack([w.xy[None, :], w.route[w.next_i:]]) for w in self._walkers]

    def predict_people(self, steps: int) -> np.ndarray:
        """Privileged (for the expert): (steps, N, 2) where every person's root will be
        after each of the next ``steps`` control steps while the robot stands where it
        is (``people_forecast(steps).positions()``); the world itself is not touched."""
        return self.people_forecast(steps).positions()

    def people_forecast(self, steps: int) -> PeopleForecast:
        """Privileged (for the expert): the next ``steps`` control steps of every person
        for any robot track (``PeopleForecast.positions``): copies of the walkers, with
        their random state, walk on (pauses and the next routes included), and step
        aside for the robot as it will be, so the forecast of a robot that drives the
        track it is given is exact; the world itself is not touched."""
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        n = len(self._walkers)
        base = np.empty((steps, n, 2))
        yaw = np.empty((steps, n))
        for i, w in enumerate(self._walkers):
            ghost = copy.copy(w)                       # route arrays are replaced, never mutated
            ghost.rng = copy.deepcopy(w.rng)
            for k in range(steps):
                ghost.walk(DT)
                base[k, i], yaw[k, i] = ghost.base, ghost.yaw
        free_at = self._walkers[0].free_at if self._walkers else None   # the rule the walkers step with
        return PeopleForecast(base, yaw, np.array([w.offset for w in self._walkers]).reshape(n, 2),
                              np.array([w.xy for w in self._walkers]).reshape(n, 2),
                              np.asarray(self.robot_pose()[:2], dtype=np.float64), DT, free_at)

    def people_speeds(self) -> np.ndarray:
        """(N,) walking speed of every person, m/s (0 while pausing is not reflected here)."""
        return np.array([w.speed for w in self._walkers])

    def people_pause_left(self) -> np.ndarray:
        """Privileged: (N,) seconds each person will still stand still (0 = walking)."""
        return np.array([w.pause_left for w in self._walkers])

    @property
    def people_done(self) -> np.ndarray:
        """(N,) bool: finished the route of its PersonSpec (it then walks new routes)."""
        return np.array([w.routes_done > 0 for w in self._walkers], dtype=bool)

    def person_contacts(self) -> set[int]:
        """Indices of people whose geoms touched the robot during the last step."""
        return set(self._contacts)

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), rotation (3, 3)) of the robot camera in the world; the
        rotation's columns are the MuJoCo camera axes (x right, y up, looking along -z)."""
        return (self.data.cam_xpos[self._cam].copy(), self.data.cam_xmat[self._cam].reshape(3, 3).copy())

    def line_of_sight(self, p_xyz, q_xyz) -> bool:
        """True if the segment p-q is not blocked by walls or furniture (people and the
        robot are ignored)."""
        p = np.asarray(p_xyz, dtype=np.float64).reshape(3)
        vec = np.asarray(q_xyz, dtype=np.float64).reshape(3) - p
        if not np.any(vec):
            return True
        dist = mujoco.mj_ray(self.model, self.data, p, vec, RAY_GROUPS, 1, -1, self._ray_geomid)
        return not (0.0 <= dist < 1.0)

    # ------------------------------------------------------------------ rendering
    def _renderer(self, h: int, w: int) -> mujoco.Renderer:
        r = self._renderers.get((h, w))
        if r is None:
            r = make_renderer(self.model, h, w)
            for flag in CAMERA_FLAGS_OFF:
                r.scene.flags[flag] = 0
            self._renderers[(h, w)] = r
            _LIVE_RENDERING_WORLDS.add(self)
            _register_exit_close()
        return r

    def render(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        """(H, W, 3) uint8 RGB from the robot camera, 90 deg horizontal FOV at any aspect."""
        h = self.image_size[0] if height is None else int(height)
        w = self.image_size[1] if width is None else int(width)
        if h <= 0 or w <= 0 or h > self.model.vis.global_.offheight or w > self.model.vis.global_.offwidth:
            raise ValueError(f"render size {w}x{h} must be positive and within the offscreen buffer "
                             f"{self.model.vis.global_.offwidth}x{self.model.vis.global_.offheight}")
        self.model.cam_fovy[self._cam] = robot_mod.hfov_to_fovy(robot_mod.HFOV_DEG, w, h)
        r = self._renderer(h, w)
        r.update_scene(self.data, camera=self._cam, scene_option=self._vopt)
        return r.render().copy()

    def render_labels(self, width: int | None = None, height: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The camera's free dense labels, with the same view as ``render``: (geom id (H, W) int32,
        -1 where no geom is seen; depth (H, W) float32, metres along the optical axis)."""
        h = self.image_size[0] if height is None else int(height)
        w = self.image_size[1] if width is None else int(width)
        self.model.cam_fovy[self._cam] = robot_mod.hfov_to_fovy(robot_mod.HFOV_DEG, w, h)
        key = ("labels", h, w)
        r = self._renderers.get(key)
        if r is None:
            r = make_renderer(self.model, h, w)
            self._renderers[key] = r
            _LIVE_RENDERING_WORLDS.add(self)
            _register_exit_close()
        r.update_scene(self.data, camera=self._cam, scene_option=self._vopt)
        r.enable_segmentation_rendering()
        seg = r.render()                                    # (H, W, 2): object id, object type
        r.disable_segmentation_rendering()
        geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1).astype(np.int32)
        r.enable_depth_rendering()
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        return geom, depth

    def close(self) -> None:
        """Free the GL contexts (also done at garbage collection)."""
        for r in getattr(self, "_renderers", {}).values():
            try:
                r.close()
            except Exception:   # EGL teardown at interpreter exit can fail harmlessly
                pass
        if getattr(self, "_renderers", None):
            self._renderers.clear()

    def __del__(self):
        self.close()
