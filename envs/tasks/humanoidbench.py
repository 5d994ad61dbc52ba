"""HumanoidBench locomotion tasks on MJX: ``h1hand-<task>`` (61 actuators) and ``h1-<task>`` (19).

The robot comes from :mod:`envs.robots.h1` and each task's obstacles and objects from
:mod:`envs.robots.scenes`, both built in code. Rewards, terminations, resets and
observations follow HumanoidBench's own definitions (its task code and MJCF files); what
differs from the original (collision primitives, solver settings, pole capsules) is listed
in docs/humanoidbench.md, which is why returns are "HumanoidBench-like", not identical.

Common to every task: control at 50 Hz (10 physics steps of 2 ms per action), 1000 agent
steps per episode, actions in [-1, 1] mapped onto the position actuators' ctrlranges.
Reset: the task's keyframe plus U(-0.01, 0.01) on every qpos entry (free task bodies too;
the root quaternion is left unnormalized, as the original does), zero velocity.
Observation: qpos then qvel of the whole model (robot and free task bodies); reach appends
the left hand's position and the goal.

Shared quantities (timing of :mod:`envs.base`: kinematics, contacts and actuator forces as
computed inside the last physics substep; qpos/qvel after it):

- head height ``h``: z of site ``head``; upright ``u``: zz of ``torso_link``'s rotation;
- ``v``: linear velocity of the robot's centre of mass (the pelvis subtree);
- ``f``: actuator forces.

Terms (``tol`` is :func:`envs.rewards.tolerance`):

- S = tol(h, [1.65, inf), 0.4125) * tol(u, [0.9, inf), 1.9, linear, 0)
- C = (4 + mean_i tol(f_i, [0, 0], 10, quadratic, 0)) / 5
- M(v*) = (5 tol(v_x, [v*, inf), v*, linear, 0) + 1) / 6
- D = mean over x, y of tol(v_xy, [0, 0], 2)
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs.base import MjxEnv, center_of_mass_velocity
from envs.rewards import tolerance
from envs.robots import h1, scenes

TASKS = scenes.TASKS
ROBOTS = h1.ROBOTS

STAND_HEIGHT = 1.65
WALK_SPEED, RUN_SPEED = 1.0, 5.0
_INF = float("inf")

# Maze: checkpoints of the stages 0..4 and the direction to move in at stages 1..3.
MAZE_CHECKPOINTS = np.array([(0.0, 0.0), (3.0, 0.0), (3.0, 6.0), (6.0, 6.0), (6.0, 6.0)], np.float32)
MAZE_DIRECTIONS = np.array([(1.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 0.0), (0.0, 0.0)], np.float32)
MAZE_REACHED = 0.4  # m, pelvis xy to the current checkpoint
MAZE_LAST_STAGE = 4

REACH_GOAL_LOW = np.array([-2.0, -2.0, 0.2], np.float32)
REACH_GOAL_HIGH = np.array([2.0, 2.0, 2.0], np.float32)

CRAWL_PELVIS_QUAT = np.array([0.75, 0.0, 0.65, 0.0], np.float32)  # as the original, not normalized
CONTACT_PENALTY = 0.1

# Per-control-step reward bounds (documentation; an agent step sums action_repeat of them).
_REWARD_RANGE = {"reach": (-_INF, 20.0), "maze": (0.0, 401.0)}

# Termination: (quantity, threshold); the episode ends when the quantity falls below it.
_TERMINATION = {
    "stand": ("pelvis_z", 0.2), "walk": ("pelvis_z", 0.2), "run": ("pelvis_z", 0.2),
    "hurdle": ("pelvis_z", 0.2), "maze": ("pelvis_z", 0.2),
    "sit_simple": ("pelvis_z", 0.5), "sit_hard": ("pelvis_z", 0.5), "pole": ("pelvis_z", 0.5),
    "balance_simple": ("pelvis_z", 0.8), "balance_hard": ("pelvis_z", 0.8),
    "stair": ("upright", 0.1), "slide": ("upright", 0.1),
}


@dataclasses.dataclass(frozen=True)
class HumanoidBenchConfig:
    robot: str = "h1hand"
    task: str = "walk"
    episode_length: int = 1000
    action_repeat: int = 1
    hand_collisions: bool = False


def _geom_ids(model, names) -> np.ndarray:
    return np.array([model.geom(n).id for n in names], np.int32)


class HumanoidBench(MjxEnv):
    """One HumanoidBench locomotion task for robot ``h1hand`` or ``h1``."""

    def __init__(self, config: HumanoidBenchConfig = HumanoidBenchConfig()):
        if config.task not in TASKS:
            raise ValueError(f"unknown HumanoidBench task '{config.task}'; valid tasks: {', '.join(TASKS)}")
        spec = h1.robot_spec(config.robot, hand_collisions=config.hand_collisions)
        scene = scenes.add_scene(spec, config.task)
        mj_model = spec.compile()
        super().__init__(mj_model, n_substeps=10, action_repeat=config.action_repeat,
                         episode_length=config.episode_length)
        self.task, self.robot, self.scene = config.task, config.robot, scene
        self.control_reward_range = _REWARD_RANGE.get(config.task, (0.0, 1.0))
        m = mj_model

        # Keyframe: the robot's (with the task's root pose and joint overrides), then the task bodies.
        robot_qpos = np.array(h1.standing_qpos(config.robot), np.float64)
        if scene.robot_root_qpos is not None:
            robot_qpos[:7] = scene.robot_root_qpos
        for index, value in scene.robot_joint_qpos_overrides.items():
            robot_qpos[index] = value
        keyframe = np.concatenate([robot_qpos, np.asarray(scene.free_body_qpos, np.float64)])
        if keyframe.shape != (m.nq,):
            raise ValueError(f"{config.robot}-{config.task}: keyframe has {keyframe.size} entries, model nq {m.nq}")
        self._keyframe = jnp.asarray(keyframe, jnp.float32)
        self._robot_nq, self._robot_nv = robot_qpos.size, robot_qpos.size - 1

        self._pelvis = m.body("pelvis").id
        self._torso = m.body("torso_link").id
        self._head = m.site("head").id
        self._imu = m.site("imu").id
        self._left_hand = m.site("left_hand").id
        self._feet = np.array([m.site("left_foot").id, m.site("right_foot").id])
        # Bodies of the pelvis subtree (the robot): their mass-weighted com velocity is ``v``.
        robot_bodies = np.array([m.body_rootid[b] == self._pelvis for b in range(m.nbody)])
        self._robot_mass = jnp.asarray(np.where(robot_bodies, m.body_mass, 0.0), jnp.float32)
        self._robot_total_mass = float(m.body_mass[robot_bodies].sum())

        self._floor = int(m.geom("floor").id)
        self._penalty_geoms = jnp.asarray(_geom_ids(m, scene.penalty_geoms))
        if config.task.startswith("sit"):
            self._chair = m.body("chair").id
        if config.task.startswith("balance"):
            body_geoms = lambda body: jnp.asarray(np.flatnonzero(m.geom_bodyid == m.body(body).id))  # noqa: E731
            self._sphere_geoms, self._board_geoms = body_geoms("rolling_pivot"), body_geoms("stand_board")
        self._goal_mocap = int(m.body_mocapid[m.body("goal").id]) if config.task == "reach" else -1

    # ------------------------------------------------------------------ reset
    def _reset_data(self, key):
        # Kinematics only: the observation is qpos, qvel (and reach's hand site); the first
        # step computes forces and contacts. Half the compile of a full forward.
        return self._fresh_data(key, self.make_kinematics)

    def _reset_data_for_step(self, key):
        # The training auto-reset, drawn every step: positions alone, since the next step
        # recomputes everything else (a third less env step program to compile); reach's
        # observation reads the hand's site, so it keeps the kinematics.
        return self._fresh_data(key, self.make_kinematics if self.task == "reach" else self.make_positions)

    def _fresh_data(self, key, make_data):
        key_qpos, key_info = jax.random.split(key)
        info = self.initial_info(key_info)
        data = make_data(self.reset_qpos(key_qpos))
        if self.task == "reach":  # the marker shows the goal (rendering only; no contacts)
            data = data.replace(mocap_pos=data.mocap_pos.at[self._goal_mocap].set(info["goal"]))
        return data, info

    def reset_qpos(self, key):
        """float[nq]: the keyframe with U(-0.01, 0.01) on every entry; sit_hard then places the
        robot at a random (x, y, yaw) in front of the chair (overwriting, no noise on the yaw)."""
        key_noise, key_x, key_y, key_yaw = jax.random.split(key, 4)
        qpos = self._keyframe + jax.random.uniform(key_noise, self._keyframe.shape, minval=-0.01, maxval=0.01)
        if self.task == "sit_hard":
            x = jax.random.uniform(key_x, (), minval=0.2, maxval=0.4)
            y = jax.random.uniform(key_y, (), minval=-0.15, maxval=0.15)
            yaw = jax.random.uniform(key_yaw, (), minval=-1.8, maxval=1.8)
            quat = jnp.stack([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])
            qpos = qpos.at[0].set(x).at[1].set(y).at[3:7].set(quat)
        return qpos

    def initial_info(self, key) -> dict[str, Any]:
        """The task's episode state: reach's goal, maze's stage and direction."""
        if self.task == "reach":
            return {"goal": jax.random.uniform(key, (3,), minval=REACH_GOAL_LOW, maxval=REACH_GOAL_HIGH)}
        if self.task == "maze":
            return {"maze_stage": jnp.zeros((), jnp.int32), "maze_direction": jnp.asarray(MAZE_DIRECTIONS[0])}
        return {}

    @property
    def suite(self) -> str:
        return "humanoidbench"

    @property
    def can_terminate(self) -> bool:
        return self.task in _TERMINATION or self.task.startswith("balance")

    # ------------------------------------------------------------------ quantities
    def head_height(self, data):
        return data.site_xpos[self._head, 2]

    def torso_upright(self, data):
        return data.xmat[self._torso, 2, 2]

    def center_of_mass_velocity(self, data):
        """float[3] linear velocity of the robot's centre of mass (the pelvis subtree)."""
        return center_of_mass_velocity(self.mjx_model, data, self._robot_mass, self._robot_total_mass)

    def in_contact(self, data, geoms, other_than=None):
        """Whether any geom of ``geoms`` touches (distance <= 0) a geom not in ``other_than``."""
        contact = data._impl.contact
        a, b = contact.geom[:, 0], contact.geom[:, 1]
        touching = contact.dist <= 0
        a_in, b_in = jnp.isin(a, geoms), jnp.isin(b, geoms)
        if other_than is None:
            hit = a_in | b_in
        else:
            hit = (a_in & ~jnp.isin(b, other_than)) | (b_in & ~jnp.isin(a, other_than))
        return jnp.any(touching & hit)

    def standing(self, data, upright_bound=0.9):
        standing = tolerance(self.head_height(data), bounds=(STAND_HEIGHT, _INF), margin=STAND_HEIGHT / 4)
        upright = tolerance(self.torso_upright(data), bounds=(upright_bound, _INF), sigmoid="linear", margin=1.9,
                            value_at_margin=0.0)
        return standing * upright

    def small_control(self, data):
        force = tolerance(data.actuator_force, margin=10.0, value_at_margin=0.0, sigmoid="quadratic")
        return (4.0 + jnp.mean(force)) / 5.0

    def move(self, data, speed):
        vx = self.center_of_mass_velocity(data)[0]
        move = tolerance(vx, bounds=(speed, _INF), margin=speed, value_at_margin=0.0, sigmoid="linear")
        return (5.0 * move + 1.0) / 6.0

    def dont_move(self, data):
        return jnp.mean(tolerance(self.center_of_mass_velocity(data)[:2], margin=2.0))

    # ------------------------------------------------------------------ contract hooks
    def _observe(self, data, info):
        parts = [data.qpos, data.qvel]
        if self.task == "reach":
            parts += [data.site_xpos[self._left_hand], info["goal"]]
        return jnp.concatenate(parts)

    def _reward(self, data, action, info):
        reward, terms, info = getattr(self, f"_reward_{self.task}")(data, info)
        quantity, threshold = _TERMINATION.get(self.task, (None, None))
        if quantity == "pelvis_z":
            terminated = data.qpos[2] < threshold
        elif quantity == "upright":
            terminated = self.torso_upright(data) < threshold
        else:
            terminated = jnp.zeros((), jnp.bool_)
        if self.task.startswith("balance"):
            terminated = terminated | self._balance_failed(data)
        return reward, terms, terminated, info

    # ------------------------------------------------------------------ rewards, one per task
    def _locomotion(self, data, speed):
        c, s, m = self.small_control(data), self.standing(data), self.move(data, speed)
        return c * s * m, {"small_control": c, "standing": s, "move": m}

    def _reward_stand(self, data, info):
        c, s, d = self.small_control(data), self.standing(data), self.dont_move(data)
        return c * s * d, {"small_control": c, "standing": s, "dont_move": d}, info

    def _reward_walk(self, data, info):
        return (*self._locomotion(data, WALK_SPEED), info)

    def _reward_run(self, data, info):
        return (*self._locomotion(data, RUN_SPEED), info)

    def _reward_reach(self, data, info):
        distance = jnp.linalg.norm(data.site_xpos[self._left_hand] - info["goal"])
        healthy = 5.0 * data.xmat[self._pelvis, 2, 2]
        motion = -1e-4 * jnp.sum(data.qvel[: self._robot_nv] ** 2)
        near = 5.0 * (distance < 1.0)
        at = 10.0 * (distance < 0.05)
        terms = {"healthy": healthy, "motion": motion, "near_goal": near, "at_goal": at, "distance": distance}
        return healthy + motion + near + at, terms, info

    def _reward_hurdle(self, data, info):
        c, s, m = self.small_control(data), self.standing(data, upright_bound=0.8), self.move(data, RUN_SPEED)
        wall = jnp.where(self.in_contact(data, self._penalty_geoms), CONTACT_PENALTY, 1.0)
        return c * s * m * wall, {"small_control": c, "standing": s, "move": m, "wall": wall}, info

    def _reward_crawl(self, data, info):
        imu = data.site_xpos[self._imu]
        c, m = self.small_control(data), self.move(data, WALK_SPEED)
        low = jnp.minimum(tolerance(imu[2], bounds=(0.6, 1.0), margin=1.0),
                          tolerance(self.head_height(data), bounds=(0.6, 1.0), margin=1.0))
        quat = tolerance(jnp.linalg.norm(data.xquat[self._pelvis] - CRAWL_PELVIS_QUAT), margin=1.0)
        in_tunnel = ((imu[1] >= -1.0) & (imu[1] <= 1.0)).astype(jnp.float32)
        reward = (0.1 * c + 0.25 * low + 0.4 * m + 0.25 * quat) * in_tunnel
        terms = {"small_control": c, "crouch": low, "move": m, "orientation": quat, "in_tunnel": in_tunnel}
        return reward, terms, info

    def _reward_maze(self, data, info):
        stage = info["maze_stage"]
        checkpoints = jnp.asarray(MAZE_CHECKPOINTS)
        # The stage advances before this step's terms (the first step already moves 0 -> 1).
        reached = jnp.linalg.norm(data.xpos[self._pelvis, :2] - checkpoints[stage]) < MAZE_REACHED
        advance = reached & (stage < MAZE_LAST_STAGE)
        stage = jnp.where(advance, stage + 1, stage)
        direction = jnp.where(advance, jnp.asarray(MAZE_DIRECTIONS)[stage], info["maze_direction"])
        bonus = jnp.where(advance, 100.0 * stage, 0.0)

        v = self.center_of_mass_velocity(data)
        follow = (tolerance(v[0] - 2.0 * direction[0], margin=1.0, sigmoid="linear", value_at_margin=0.0)
                  * tolerance(v[1] - 2.0 * direction[1], margin=1.0, sigmoid="linear", value_at_margin=0.0))
        follow = jnp.where(stage == MAZE_LAST_STAGE, 1.0, follow)
        m = (5.0 * follow + 1.0) / 6.0
        s, c = self.standing(data), self.small_control(data)
        proximity = tolerance(jnp.linalg.norm(checkpoints[stage] - data.site_xpos[self._imu, :2]), margin=1.0)
        wall = jnp.where(self.in_contact(data, self._penalty_geoms), CONTACT_PENALTY, 1.0)
        reward = (0.2 * s * c + 0.4 * m + 0.4 * proximity) * wall + bonus
        terms = {"standing": s, "small_control": c, "move": m, "checkpoint_proximity": proximity, "wall": wall,
                 "stage_bonus": bonus, "stage": stage.astype(jnp.float32)}
        return reward, terms, {**info, "maze_stage": stage, "maze_direction": direction}

    def _reward_sit(self, data, info):
        x, y, z = data.qpos[0], data.qpos[1], data.qpos[2]
        chair = data.xpos[self._chair]
        height = tolerance(z, bounds=(0.68, 0.72), margin=0.2)
        over_chair = (tolerance(x - chair[0], bounds=(-0.19, 0.19), margin=0.2)
                      * tolerance(y - chair[1], margin=0.1))
        upright = tolerance(self.torso_upright(data), bounds=(0.95, _INF), sigmoid="linear", margin=0.9,
                            value_at_margin=0.0)
        posture = tolerance(self.head_height(data) - data.site_xpos[self._imu, 2], bounds=(0.35, 0.45), margin=0.3)
        c, d = self.small_control(data), self.dont_move(data)
        reward = c * d * (0.5 * height + 0.5 * over_chair) * upright * posture
        terms = {"small_control": c, "dont_move": d, "sitting_height": height, "over_chair": over_chair,
                 "upright": upright, "posture": posture}
        return reward, terms, info

    _reward_sit_simple = _reward_sit
    _reward_sit_hard = _reward_sit

    def _reward_balance(self, data, info):
        c, d = self.small_control(data), self.dont_move(data)
        standing = tolerance(self.head_height(data), bounds=(2.02, _INF), margin=STAND_HEIGHT / 4)
        upright = tolerance(self.torso_upright(data), bounds=(0.9, _INF), sigmoid="linear", margin=1.9,
                            value_at_margin=0.0)
        return c * d * standing * upright, {"small_control": c, "dont_move": d, "standing": standing,
                                            "upright": upright}, info

    _reward_balance_simple = _reward_balance
    _reward_balance_hard = _reward_balance

    def _balance_failed(self, data):
        floor = jnp.asarray([self._floor])
        allowed_for_sphere = jnp.concatenate([floor, self._board_geoms])
        sphere_astray = self.in_contact(data, self._sphere_geoms, other_than=allowed_for_sphere)
        floor_touched = self.in_contact(data, floor, other_than=self._sphere_geoms)
        return sphere_astray | floor_touched

    def _reward_climb(self, data, info):
        h = self.head_height(data)
        feet = data.site_xpos[self._feet, 2]
        left = tolerance(h - feet[0], bounds=(1.2, _INF), margin=0.45)
        right = tolerance(h - feet[1], bounds=(1.2, _INF), margin=0.45)
        upright = tolerance(self.torso_upright(data), bounds=(0.5, _INF), sigmoid="linear", margin=1.9,
                            value_at_margin=0.0)
        c, m = self.small_control(data), self.move(data, WALK_SPEED)
        return c * left * right * upright * m, {"small_control": c, "left_foot_below_head": left,
                                                "right_foot_below_head": right, "upright": upright, "move": m}, info

    _reward_stair = _reward_climb
    _reward_slide = _reward_climb

    def _reward_pole(self, data, info):
        c, s, m = self.small_control(data), self.standing(data), self.move(data, 0.5)
        pole = jnp.where(self.in_contact(data, self._penalty_geoms, other_than=jnp.asarray([self._floor])),
                         CONTACT_PENALTY, 1.0)
        return (0.5 * c * s + 0.5 * m) * pole, {"small_control": c, "standing": s, "move": m, "pole": pole}, info
