"""DM Control humanoid stand / walk / run on the humanoid MJCF shipped with mujoco-mjx.

The model is read at run time from the installed ``mujoco-mjx`` wheel
(``mujoco/mjx/test_data/humanoid/humanoid.xml``, 21 actuators, nq 28, nv 27) and changed in
code only in one respect: that file lets only the feet touch the floor, so every other
body geom gets an explicit floor contact pair too (a fallen humanoid lies on the floor
instead of sinking through it and can push itself up). There are no self-collisions, and
the solver settings are the file's (timestep 0.005 s, 1 iteration, 4 line-search steps).

Rewards follow DM Control's humanoid: ``small_control * standing * upright * move`` with
stand height 1.4 m (head), upright from the torso's zz orientation, ``move`` on the
horizontal centre-of-mass speed for walk (1 m/s) and run (10 m/s) and ``dont_move`` for
stand. Observation (67): joint angles (21), head height, four extremity positions in the
torso frame (12), torso vertical orientation (3), centre-of-mass velocity (3), qvel (27).

Reset as DM Control: limited hinge joints uniform within their ranges, a uniformly random
root orientation, zero velocity; where that would put a geom below the floor the body is
lifted until it touches (DM Control instead redraws until nothing penetrates).

TD-MPC2 convention: control step 0.025 s (5 physics steps), action repeat 2 with rewards
summed, 500 agent steps per episode (1000 control steps), ``steps`` counts agent steps.
Per agent step the reward lies in [0, 2]. Kinematic quantities follow the timing
convention of :mod:`envs.base` (one physics substep, 5 ms, before ``qpos``).
"""

from __future__ import annotations

import dataclasses
from importlib import resources

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.base import MjxEnv, center_of_mass_velocity
from envs.rewards import tolerance

STAND_HEIGHT = 1.4
WALK_SPEED = 1.0
RUN_SPEED = 10.0

_EXTREMITIES = ("hand_left", "foot_left", "hand_right", "foot_right")  # DMC order: left, right


def humanoid_xml_path():
    """Path of the humanoid MJCF inside the installed mujoco-mjx package."""
    path = resources.files("mujoco.mjx") / "test_data" / "humanoid" / "humanoid.xml"
    if not path.is_file():
        raise FileNotFoundError(
            f"humanoid model not found at {path}: install mujoco-mjx==3.17.0 (pip install -e .)"
        )
    return path


def build_humanoid_model() -> mujoco.MjModel:
    """The packaged humanoid with floor contact pairs for every body geom."""
    spec = mujoco.MjSpec.from_file(str(humanoid_xml_path()))
    paired = {(p.geomname1, p.geomname2) for p in spec.pairs}
    for geom in spec.geoms:
        if geom.name in ("", "floor") or (geom.name, "floor") in paired:
            continue
        spec.add_pair(name=f"{geom.name}_floor", geomname1=geom.name, geomname2="floor")
    return spec.compile()


@dataclasses.dataclass(frozen=True)
class HumanoidConfig:
    episode_length: int = 500
    action_repeat: int = 2
    move_speed: float = WALK_SPEED


class Humanoid(MjxEnv):
    """DM Control humanoid with target horizontal speed ``move_speed`` (0: stand still)."""

    control_reward_range = (0.0, 1.0)

    def __init__(self, config: HumanoidConfig = HumanoidConfig()):
        mj_model = build_humanoid_model()
        super().__init__(
            mj_model,
            n_substeps=5,
            action_repeat=config.action_repeat,
            episode_length=config.episode_length,
        )
        if config.move_speed < 0:
            raise ValueError(f"move_speed must be non-negative, got {config.move_speed}")
        self._move_speed = float(config.move_speed)
        self._torso = mj_model.body("torso").id
        self._head = mj_model.body("head").id
        self._extremities = np.array([mj_model.body(n).id for n in _EXTREMITIES])
        self._body_mass = jnp.asarray(mj_model.body_mass, jnp.float32)
        self._total_mass = float(mj_model.body_mass.sum())

        # Reset sampling: limited hinges uniform in range; everything else at qpos0.
        hinge = mj_model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
        limited = mj_model.jnt_limited.astype(bool)
        self._hinge_qpos = jnp.asarray(mj_model.jnt_qposadr[hinge & limited])
        self._hinge_range = jnp.asarray(mj_model.jnt_range[hinge & limited], jnp.float32)
        self._qpos0 = jnp.asarray(mj_model.qpos0, jnp.float32)

        # Geoms that can touch the floor, for the lift at reset: capsules and spheres only.
        floor = mj_model.geom("floor").id
        touching = sorted({int(g) for g in np.concatenate([mj_model.pair_geom1, mj_model.pair_geom2]) if g != floor})
        types = mj_model.geom_type[touching]
        allowed = (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE)
        if not np.isin(types, allowed).all():
            raise ValueError("humanoid reset lift supports capsule and sphere geoms only")
        self._lift_geoms = jnp.asarray(touching)
        self._lift_radius = jnp.asarray(mj_model.geom_size[touching, 0], jnp.float32)
        is_capsule = types == mujoco.mjtGeom.mjGEOM_CAPSULE
        self._lift_half_length = jnp.asarray(np.where(is_capsule, mj_model.geom_size[touching, 1], 0.0), jnp.float32)

    # ------------------------------------------------------------------ reset
    def _reset_data(self, key):
        key_joints, key_quat = jax.random.split(key)
        lo, hi = self._hinge_range.T
        angles = jax.random.uniform(key_joints, lo.shape, minval=lo, maxval=hi)
        quat = jax.random.normal(key_quat, (4,))
        quat = quat / jnp.linalg.norm(quat)
        qpos = self._qpos0.at[self._hinge_qpos].set(angles).at[3:7].set(quat)
        # Lift so that the lowest floor-touching geom point is at z >= 0.
        data = self.make_kinematics(qpos)
        lowest = jnp.min(self._lowest_point(data))
        qpos = qpos.at[2].add(jnp.maximum(0.0, -lowest))
        return self.make_data(qpos), {}

    def _lowest_point(self, data):
        pos = data.geom_xpos[self._lift_geoms]
        axis_z = data.geom_xmat[self._lift_geoms, 2, 2]  # z component of the capsule axis
        return pos[:, 2] - jnp.abs(axis_z) * self._lift_half_length - self._lift_radius

    # ------------------------------------------------------------------ quantities
    def head_height(self, data):
        return data.xpos[self._head, 2]

    def torso_upright(self, data):
        return data.xmat[self._torso, 2, 2]

    def center_of_mass_velocity(self, data):
        """Linear velocity of the whole body's centre of mass (DMC's torso subtree)."""
        return center_of_mass_velocity(self.mjx_model, data, self._body_mass, self._total_mass)

    def extremities(self, data):
        torso_frame = data.xmat[self._torso]
        rel = data.xpos[self._extremities] - data.xpos[self._torso]
        return (rel @ torso_frame).reshape(-1)

    # ------------------------------------------------------------------ contract hooks
    def _observe(self, data, info):
        return jnp.concatenate(
            [
                data.qpos[7:],
                self.head_height(data)[None],
                self.extremities(data),
                data.xmat[self._torso, 2, :],
                self.center_of_mass_velocity(data),
                data.qvel,
            ]
        )

    def _reward(self, data, action, info):
        standing = tolerance(self.head_height(data), bounds=(STAND_HEIGHT, float("inf")), margin=STAND_HEIGHT / 4)
        upright = tolerance(
            self.torso_upright(data), bounds=(0.9, float("inf")), sigmoid="linear", margin=1.9, value_at_margin=0.0
        )
        small_control = tolerance(data.ctrl, margin=1.0, value_at_margin=0.0, sigmoid="quadratic").mean()
        small_control = (4.0 + small_control) / 5.0
        com_velocity = self.center_of_mass_velocity(data)
        terms = {"standing": standing, "upright": upright, "small_control": small_control}
        if self._move_speed == 0:
            move = tolerance(com_velocity[:2], margin=2.0).mean()
            terms["dont_move"] = move
        else:
            speed = jnp.linalg.norm(com_velocity[:2])
            move = tolerance(
                speed, bounds=(self._move_speed, float("inf")), margin=self._move_speed,
                value_at_margin=0.0, sigmoid="linear",
            )
            move = (5.0 * move + 1.0) / 6.0
            terms["move"] = move
        reward = small_control * standing * upright * move
        return reward, terms, jnp.zeros((), jnp.bool_), info
