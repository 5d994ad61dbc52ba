"""HumanoidBench locomotion scenes (obstacles, task objects, markers) built with ``mujoco.MjSpec``.

``add_scene(spec, task)`` adds task ``task``'s geometry to ``spec.worldbody`` (which already
holds the floor plane ``floor``) and returns a :class:`SceneInfo` naming what the task needs
later (penalty geoms, free bodies and their keyframe qpos, markers). Every number below is
taken from the HumanoidBench reference MJCF (``tasks/*.xml``, ``locomotion/generated_xml_*.xml``,
``envs/h1hand_pos_<task>.xml``); the regular layouts (pole rows, hurdles, stair steps, maze
blocks, ramps) are generated here with loops. ``tests/test_scenes.py`` compares the result
with the reference where it is present; nothing here reads it.

Call ``add_scene`` after the robot is added, so the free bodies' qpos follows the robot's qpos
as in the reference keyframes (``robot qpos + SceneInfo.free_body_qpos``).

Contact convention (the whole env follows it): static scene geoms contype=0, conaffinity=1
(they touch the robot, contype 1 / conaffinity 0, and free bodies, never the floor or each
other); free-body geoms contype=1, conaffinity=1; every geom margin=0, gap=0. Friction and
condim are MuJoCo's defaults, as in the reference.

Names: a geom keeps the reference's name where the reference names its collision geom
(``block_collision_RC``, ``pole_rR_cC``, ``left_barrier_collision``, ``stand_board_collision``,
...), else the name of its visual twin (``stair_50_layer_0``, pole ``left_barrier``, tunnel
``left_wall``), else a new descriptive one (``hurdle_1``, ``ramp_0``, ``stair_left_wall``).

Deviations from the reference, and why:
- Poles are capsules (radius 0.05, half-length 1, centre z = 1), not cylinders: MJX cannot
  collide cylinders with boxes, spheres or meshes. The side surface is the same; the round
  caps reach 5 cm below the floor (no pole-floor contacts exist) and 5 cm above 2 m.
- Only collision geometry is built; each collision geom carries an rgba so it can be drawn.
  The reference's separate visual-only geoms (hurdle frames, chair legs and seat plate,
  duplicate boxes, the black checkpoint spheres) are left out: they never collide, and the
  450 hurdle-frame boxes alone would cost MJX kinematics every step.
- The sit_hard chair's mass comes in the reference from those visual geoms (its collision
  geoms have mass 0); here the chair body gets the resulting inertial explicitly (mass,
  centre of mass, full inertia, compiled from the reference). The balance board and sphere
  get theirs from their one geom at density 1000, which gives the reference's values exactly.
- reach: the goal marker is a mocap body ``goal`` with a site ``goal`` (the reference has
  no marker in the model); the task moves it per episode through ``mjx.Data.mocap_pos``.
- Collision geoms are placed straight in the world body instead of the reference's static
  wrapper bodies (``hurdle_array``, ``tunnel``, ``stairs``, ``slides``, ...); their world
  poses are the same. ``chair`` (sit_simple) and ``rolling_pivot`` (balance_simple) stay
  static bodies, because the tasks read their frames.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import mujoco
import numpy as np

from envs import HUMANOIDBENCH_TASKS

TASKS = HUMANOIDBENCH_TASKS  # the registry's list (envs/__init__.py), in the benchmark's order

_BOX = mujoco.mjtGeom.mjGEOM_BOX
_SPHERE = mujoco.mjtGeom.mjGEOM_SPHERE
_CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE
_MESH = mujoco.mjtGeom.mjGEOM_MESH

_IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, eq=False)
class SceneInfo:
    """Names (and keyframe values) of what ``add_scene`` built for one task."""

    task: str
    geoms: tuple[str, ...] = ()  # every collision geom the scene added
    # contact of one of these with the robot (pole: with anything but the floor) -> reward x 0.1
    penalty_geoms: tuple[str, ...] = ()
    free_bodies: tuple[str, ...] = ()  # bodies with a freejoint, in qpos order
    free_body_qpos: np.ndarray = field(default_factory=lambda: np.zeros(0))  # 7 per free body
    static_bodies: tuple[str, ...] = ()  # jointless task bodies whose frame a task reads
    mocap_bodies: tuple[str, ...] = ()
    sites: tuple[str, ...] = ()  # markers, in task order (maze: checkpoints a..d)
    # robot root pos+quat of the task keyframe where it differs from walk's (0 0 0.98 1 0 0 0)
    robot_root_qpos: np.ndarray | None = None
    # robot qpos index -> keyframe value where a task's keyframe differs from walk's beyond the
    # root; empty for every task (checked against all 14 reference keyframes)
    robot_joint_qpos_overrides: dict[int, float] = field(default_factory=dict)


class _Builder:
    """Adds geoms under the contact convention and records their names."""

    def __init__(self, spec: mujoco.MjSpec):
        self.spec = spec
        self.names: list[str] = []

    def geom(self, parent, name, gtype, pos, size, rgba, *, free=False, **kw):
        g = parent.add_geom(name=name, type=gtype, pos=list(pos), size=list(size),
                            rgba=list(rgba), contype=int(free), conaffinity=1,
                            margin=0.0, gap=0.0, condim=3,
                            friction=[1.0, 0.005, 0.0001], **kw)
        self.names.append(name)
        return g

    def box(self, name, pos, half, rgba):
        return self.geom(self.spec.worldbody, name, _BOX, pos, half, rgba)


# --- hurdle: 10 bars every 7 m inside a 71 m corridor ---------------------------------------
_HURDLE_XS = tuple(7.0 * i for i in range(1, 11))
_HURDLE_HALF = (0.03, 5.0, 0.1875)  # 0.375 m tall, spans the corridor


def _hurdle(b: _Builder) -> SceneInfo:
    walls = (("left_barrier_collision", (35.0, -4.725, 1.0), (35.5, 0.275, 1.0)),
             ("right_barrier_collision", (35.0, 4.725, 1.0), (35.5, 0.275, 1.0)),
             ("behind_barrier_collision", (-0.525, 0.0, 1.0), (0.05, 5.0, 1.0)))
    for name, pos, half in walls:
        b.box(name, pos, half, (0.1, 0.1, 0.1, 0.1))
    for i, x in enumerate(_HURDLE_XS, start=1):
        b.box(f"hurdle_{i}", (x, 0.0, _HURDLE_HALF[2]), _HURDLE_HALF, (0.1, 0.1, 0.1, 1.0))
    return SceneInfo("hurdle", penalty_geoms=tuple(w[0] for w in walls))


# --- crawl: a 16 m tunnel (walls 1.55 m high, ceiling 1.15-1.55 m) starting at x = 2.2 ------
def _crawl(b: _Builder) -> SceneInfo:
    x = 2.2 + 8.0
    grey = (0.5, 0.5, 0.5, 0.3)
    b.box("left_wall", (x, -1.35, 0.775), (8.0, 0.2, 0.775), grey)
    b.box("right_wall", (x, 1.35, 0.775), (8.0, 0.2, 0.775), grey)
    b.box("ceiling", (x, 0.0, 1.35), (8.0, 1.15, 0.2), grey)
    return SceneInfo("crawl")


# --- maze: 1.5 m blocks on a 7 x 7 grid; '#' = block, row 0 at the far (+y) side -------------
_MAZE = ("#######",
         "#.....#",
         "###.#.#",
         "#.....#",
         "#.#.###",
         "#.....#",
         "#######")
_MAZE_CELL = 1.5
_MAZE_ORIGIN = (-2.25, -2.25)  # world xy of the grid's (col 0, bottom row) corner
_CHECKPOINTS = ((0.0, 0.0), (3.0, 0.0), (3.0, 6.0), (6.0, 6.0))


def _maze(b: _Builder) -> SceneInfo:
    half = _MAZE_CELL / 2
    n = len(_MAZE)
    blocks = []
    for r, line in enumerate(_MAZE):
        for c, cell in enumerate(line):
            if cell != "#":
                continue
            x = _MAZE_ORIGIN[0] + half + _MAZE_CELL * c
            y = _MAZE_ORIGIN[1] + half + _MAZE_CELL * (n - 1 - r)
            name = f"block_collision_{r}{c}"
            b.box(name, (x, y, 0.6), (half, half, 0.6), (0.4, 0.4, 0.4, 0.3))
            blocks.append(name)
    sites = []
    for label, (x, y) in zip("abcd", _CHECKPOINTS):
        name = f"intersection_{label}"
        b.spec.worldbody.add_site(name=name, pos=[x, y, 1.0], size=[0.05, 0.05, 0.05],
                                  rgba=[0.0, 0.0, 0.0, 1.0])
        sites.append(name)
    return SceneInfo("maze", penalty_geoms=tuple(blocks), sites=tuple(sites))


# --- sit: chair whose body frame is the centre of its base --------------------------------
_CHAIR_POS = (-0.25, 0.0, 0.0)
_WOOD = (0.76, 0.6, 0.42, 1.0)
# Inertial of the reference chair (all of it from its visual geoms, density 1000).
_CHAIR_MASS = 15.748
_CHAIR_COM = (-0.05912115824231649, 0.0, 0.47966471932943877)
_CHAIR_FULLINERTIA = (0.854445196384726, 0.9252890332147994, 0.7164377034967403,
                      0.0, 0.2288677597155194, 0.0)  # Ixx Iyy Izz Ixy Ixz Iyz


def _chair(b: _Builder, free: bool) -> SceneInfo:
    task = "sit_hard" if free else "sit_simple"
    body = b.spec.worldbody.add_body(name="chair", pos=list(_CHAIR_POS))
    b.geom(body, "chair_back", _BOX, (-0.23, 0.0, 0.65), (0.02, 0.21, 0.2), _WOOD, free=free)
    b.geom(body, "chair_seat", _BOX, (0.0, 0.0, 0.2375), (0.21, 0.21, 0.2375), _WOOD, free=free)
    if not free:
        return SceneInfo(task, static_bodies=("chair",))
    body.add_freejoint(name="free_chair")
    body.explicitinertial = True
    body.mass = _CHAIR_MASS
    body.ipos = list(_CHAIR_COM)
    body.fullinertia = list(_CHAIR_FULLINERTIA)
    return SceneInfo(task, free_bodies=("chair",),
                     free_body_qpos=np.array([*_CHAIR_POS, *_IDENTITY_QUAT]))


# --- balance: a board on a sphere (welded in balance_simple, free in balance_hard) ----------
_BOARD_Z, _SPHERE_Z, _SPHERE_R = 0.37, 0.17, 0.17
_BALANCE_ROOT = np.array([-0.1, 0.0, 1.38, *_IDENTITY_QUAT])  # robot stands on the board


def _balance(b: _Builder, sphere_free: bool) -> SceneInfo:
    task = "balance_hard" if sphere_free else "balance_simple"
    board = b.spec.worldbody.add_body(name="stand_board", pos=[0.0, 0.0, _BOARD_Z])
    board.add_freejoint(name="free_stand_board")
    # density 1000 over the geom gives the reference board's 19.8 kg and inertia
    b.geom(board, "stand_board_collision", _BOX, (0, 0, 0), (0.15, 0.55, 0.03),
           (0.7, 0.7, 0.7, 1.0), free=True, density=1000.0)
    pivot = b.spec.worldbody.add_body(name="rolling_pivot", pos=[0.0, 0.0, _SPHERE_Z])
    if sphere_free:
        pivot.add_freejoint(name="free_rolling_pivot")
    b.geom(pivot, "pivot_sphere_collision", _SPHERE, (0, 0, 0), (_SPHERE_R, 0, 0),
           (0.3, 0.3, 0.3, 1.0), free=sphere_free, density=1000.0)
    free = ("stand_board", "rolling_pivot") if sphere_free else ("stand_board",)
    qpos = [[0.0, 0.0, _BOARD_Z, *_IDENTITY_QUAT]]
    if sphere_free:
        qpos.append([0.0, 0.0, _SPHERE_Z, *_IDENTITY_QUAT])
    return SceneInfo(task, free_bodies=free, free_body_qpos=np.concatenate(qpos),
                     static_bodies=() if sphere_free else ("rolling_pivot",),
                     robot_root_qpos=_BALANCE_ROOT.copy())


# --- stair: 4 pyramids of 5 steps (0.18 m rise, 0.6 m tread), 6 m apart, in a corridor ------
_PYRAMID_XS = (3.2, 9.2, 15.2, 21.2)
_PYRAMID_LABELS = (50, 40, 30, 20)  # the reference's names for the four pyramids
_STEPS, _RISE, _TREAD, _BASE_HALF_X = 5, 0.18, 0.6, 2.7


def _corridor(b: _Builder, prefix: str, x: float, half_x: float, y: float, half_t: float,
              height: float, back_x: float, back_half_y: float) -> None:
    """Side walls at +-y and a back wall at back_x, all `height` tall (collision-only walls)."""
    faint = (0.9, 0.9, 0.9, 0.1)
    h = height / 2
    b.box(f"{prefix}_left_wall", (x, -y, h), (half_x, half_t, h), faint)
    b.box(f"{prefix}_right_wall", (x, y, h), (half_x, half_t, h), faint)
    b.box(f"{prefix}_back_wall", (back_x, 0.0, h), (half_t, back_half_y, h), faint)


def _stair(b: _Builder) -> SceneInfo:
    for label, x in zip(_PYRAMID_LABELS, _PYRAMID_XS):
        for k in range(_STEPS):
            b.box(f"stair_{label}_layer_{k}", (x, 0.0, _RISE * (k + 0.5)),
                  (_BASE_HALF_X - _TREAD * k, 5.0, _RISE / 2), (0.8, 0.8, 0.83, 1.0))
    _corridor(b, "stair", x=13.5, half_x=15.5, y=5.05, half_t=0.1, height=4.0,
              back_x=-2.1, back_half_y=7.25)
    return SceneInfo("stair")


# --- slide: 9 triangular prism ramps (10 m long, 1.75 m high, 10 m wide) back to back --------
# Vertices of the ramp at offset 0: base edge at x = 0.3 and 10.3, apex ridge at x = 5.3.
RAMP_VERTICES = ((0.3, 5.0, 0.0), (0.3, -5.0, 0.0), (5.3, 5.0, 1.75),
                 (5.3, -5.0, 1.75), (10.3, 5.0, 0.0), (10.3, -5.0, 0.0))
_RAMP_XS = tuple(10.0 * i for i in range(9))


def _slide(b: _Builder) -> SceneInfo:
    b.spec.add_mesh(name="ramp", uservert=[v for vert in RAMP_VERTICES for v in vert])
    for i, x in enumerate(_RAMP_XS):
        b.geom(b.spec.worldbody, f"ramp_{i}", _MESH, (x, 0.0, 0.0), (0, 0, 0),
               (0.6, 0.6, 0.6, 1.0), meshname="ramp")
    _corridor(b, "slide", x=48.85, half_x=53.0, y=5.15, half_t=0.15, height=8.0,
              back_x=-4.0, back_half_y=5.15)
    return SceneInfo("slide")


# --- pole: 41 rows 1 m apart, alternately 4 and 3 poles 1.5 m apart, in a corridor ---------
_POLE_ROWS = 41
_POLE_RADIUS, _POLE_HALF = 0.05, 1.0
_POLE_YS_ODD = (2.25, 0.75, -0.75, -2.25)  # rows 1, 3, ..., 41
_POLE_YS_EVEN = (1.5, 0.0, -1.5)  # rows 2, 4, ..., 40


def _pole(b: _Builder) -> SceneInfo:
    faint = (0.9, 0.9, 0.9, 0.2)
    b.box("left_barrier", (20.0, -3.15, 1.0), (20.75, 0.15, 1.0), faint)
    b.box("right_barrier", (20.0, 3.15, 1.0), (20.75, 0.15, 1.0), faint)
    b.box("behind_barrier", (-0.6, 0.0, 1.0), (0.15, 3.0, 1.0), faint)
    poles = []
    for r in range(1, _POLE_ROWS + 1):
        ys = _POLE_YS_ODD if r % 2 else _POLE_YS_EVEN
        for c, y in enumerate(ys, start=1):
            name = f"pole_r{r}_c{c}"
            b.geom(b.spec.worldbody, name, _CAPSULE, (float(r), y, _POLE_HALF),
                   (_POLE_RADIUS, _POLE_HALF, 0), (0.5, 0.5, 0.5, 1.0))
            poles.append(name)
    return SceneInfo("pole", penalty_geoms=tuple(poles))


def _reach(b: _Builder) -> SceneInfo:
    goal = b.spec.worldbody.add_body(name="goal", mocap=True, pos=[0.0, 0.0, 1.0])
    goal.add_site(name="goal", size=[0.05, 0.05, 0.05], rgba=[1.0, 0.2, 0.2, 1.0])
    return SceneInfo("reach", mocap_bodies=("goal",), sites=("goal",))


_BUILDERS = {
    "stand": lambda b: SceneInfo("stand"),
    "walk": lambda b: SceneInfo("walk"),
    "run": lambda b: SceneInfo("run"),
    "reach": _reach,
    "hurdle": _hurdle,
    "crawl": _crawl,
    "maze": _maze,
    "sit_simple": lambda b: _chair(b, free=False),
    "sit_hard": lambda b: _chair(b, free=True),
    "balance_simple": lambda b: _balance(b, sphere_free=False),
    "balance_hard": lambda b: _balance(b, sphere_free=True),
    "stair": _stair,
    "slide": _slide,
    "pole": _pole,
}
assert tuple(_BUILDERS) == TASKS


def add_scene(spec: mujoco.MjSpec, task: str) -> SceneInfo:
    """Add task `task`'s obstacles/objects to spec.worldbody.

    The floor is already there, named 'floor'. Raises ValueError for an unknown task.
    """
    if task not in _BUILDERS:
        raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    b = _Builder(spec)
    info = _BUILDERS[task](b)
    return dataclasses.replace(info, geoms=tuple(b.names))
