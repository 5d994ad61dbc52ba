"""HumanoidBench tasks: reward formulas against a direct numpy reference, terminations, stages.

Rewards are evaluated eagerly (no jit) on states built with MuJoCo's C engine: a qpos/qvel is
set, ``mj_forward`` computes kinematics, contacts and actuator forces, and the MJX data the
task reads is ``mjx.put_data`` of it. The reference side reads the same MuJoCo data
(``subtree_linvel`` for the centre-of-mass velocity, site positions, ``actuator_force``) and
applies HumanoidBench's reward formulas (its task code) in float64 numpy. The tasks under jit
and vmap (six compiled and run, all 28 traced) are checked in tests/test_humanoidbench_physics.py.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs._mjx import mjx
from envs.robots import scenes

RNG = np.random.default_rng(0)


# ----------------------------------------------------------------------------- numpy reference


def tol(x, lo=0.0, hi=0.0, margin=0.0, sigmoid="gaussian", value=0.1):
    x = np.asarray(x, np.float64)
    inside = (lo <= x) & (x <= hi)
    if margin == 0:
        return np.where(inside, 1.0, 0.0)
    d = np.where(x < lo, lo - x, x - hi) / margin
    if sigmoid == "gaussian":
        out = value ** (d**2)
    elif sigmoid == "linear":
        out = np.maximum(0.0, 1.0 - (1.0 - value) * d)
    else:
        out = np.where(np.sqrt(1.0 - value) * d < 1.0, 1.0 - (1.0 - value) * d**2, 0.0)
    return np.where(inside, 1.0, out)


class Ref:
    """The benchmark's shared quantities and terms, from MuJoCo data, in float64."""

    def __init__(self, m: mujoco.MjModel, d: mujoco.MjData):
        self.m, self.d = m, d
        mujoco.mj_subtreeVel(m, d)
        self.v = d.subtree_linvel[m.body("pelvis").id].copy()
        self.h = d.site("head").xpos[2]
        self.u = d.body("torso_link").xmat.reshape(3, 3)[2, 2]
        self.imu = d.site("imu").xpos.copy()

    def S(self, upright=0.9):
        return tol(self.h, 1.65, math.inf, 0.4125) * tol(self.u, upright, math.inf, 1.9, "linear", 0.0)

    def C(self):
        return (4.0 + np.mean(tol(self.d.actuator_force, 0, 0, 10.0, "quadratic", 0.0))) / 5.0

    def M(self, speed):
        return (5.0 * tol(self.v[0], speed, math.inf, speed, "linear", 0.0) + 1.0) / 6.0

    def D(self):
        return np.mean(tol(self.v[:2], 0, 0, 2.0))


# ----------------------------------------------------------------------------- constructed states


@functools.lru_cache(maxsize=None)
def make(task: str, robot: str = "h1hand"):
    return envs.make(f"{robot}-{task}")


def state(env, qpos=None, qvel=None, ctrl=None):
    """(MuJoCo data after mj_forward, the same as MJX data) at the keyframe unless given."""
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(env._keyframe) if qpos is None else qpos
    d.qvel[:] = 0.0 if qvel is None else qvel
    d.ctrl[:] = 0.0 if ctrl is None else ctrl
    mujoco.mj_forward(m, d)
    return d, mjx.put_data(m, d, impl="jax")


def random_state(env, speed=0.3):
    """Near the keyframe: joints and root perturbed, random velocities and controls."""
    m = env.mj_model
    qpos = np.asarray(env._keyframe, np.float64).copy()
    qpos[7:env._robot_nq] += RNG.normal(0.0, 0.1, env._robot_nq - 7)
    qpos[:3] += RNG.normal(0.0, 0.05, 3)
    lo, hi = m.actuator_ctrlrange.T
    return state(env, qpos, RNG.normal(0.0, speed, m.nv), RNG.uniform(lo, hi))


def reward_of(env, data, info=None):
    info = env.initial_info(jax.random.PRNGKey(0)) if info is None else info
    reward, terms, terminated, info = env._reward(data, jnp.zeros(env.action_size), info)
    return float(reward), {k: float(v) for k, v in terms.items()}, bool(terminated), info


# ----------------------------------------------------------------------------- registry and sizes

OBS = {"h1hand": 151, "h1": 51}
EXTRA_OBS = {"reach": 6, "sit_hard": 13, "balance_simple": 13, "balance_hard": 26}


def test_registry_holds_all_28_tasks():
    assert len(set(scenes.TASKS)) == 14
    names = envs.names()
    for robot in ("h1hand", "h1"):
        for task in scenes.TASKS:
            assert f"{robot}-{task}" in names


@pytest.mark.parametrize("robot", ["h1hand", "h1"])
@pytest.mark.parametrize("task", scenes.TASKS)
def test_sizes_follow_the_benchmark(task, robot):
    env = make(task, robot)
    assert env.action_size == {"h1hand": 61, "h1": 19}[robot]
    assert env.mj_model.nq + env.mj_model.nv + (6 if task == "reach" else 0) == OBS[robot] + EXTRA_OBS.get(task, 0)
    assert env.episode_length == 1000 and env.n_substeps == 10 and env.dt == pytest.approx(0.02)


# ----------------------------------------------------------------------------- the shared terms


@pytest.mark.parametrize("task,speed", [("walk", 1.0), ("run", 5.0)])
def test_locomotion_reward_matches_the_reference(task, speed):
    env = make(task)
    for _ in range(3):
        d, data = random_state(env)
        ref = Ref(env.mj_model, d)
        reward, terms, _, _ = reward_of(env, data)
        assert terms["standing"] == pytest.approx(ref.S(), abs=1e-5)
        assert terms["small_control"] == pytest.approx(ref.C(), abs=1e-5)
        assert terms["move"] == pytest.approx(ref.M(speed), abs=1e-5)
        assert reward == pytest.approx(ref.C() * ref.S() * ref.M(speed), abs=1e-5)


def test_standing_upright_at_rest_gives_full_standing_and_no_motion_penalty():
    env = make("stand")
    d, data = state(env)
    ref = Ref(env.mj_model, d)
    reward, terms, terminated, _ = reward_of(env, data)
    assert ref.h >= 1.65 and ref.u >= 0.9  # the keyframe stands
    assert terms["standing"] == 1.0 and terms["dont_move"] == pytest.approx(1.0, abs=1e-6)
    assert terms["small_control"] == pytest.approx(ref.C(), abs=1e-5)
    assert reward == pytest.approx(ref.C(), abs=1e-5) and not terminated


def test_moving_forward_at_the_target_speed_saturates_move():
    env = make("walk")
    qvel = np.zeros(env.mj_model.nv)
    qvel[0] = 1.0  # the whole robot translates at 1 m/s along x
    d, data = state(env, qvel=qvel)
    assert Ref(env.mj_model, d).v[0] == pytest.approx(1.0)
    _, terms, _, _ = reward_of(env, data)
    assert terms["move"] == pytest.approx(1.0, abs=1e-6)
    qvel[0] = 0.5
    _, terms, _, _ = reward_of(env, state(env, qvel=qvel)[1])
    assert terms["move"] == pytest.approx((5 * 0.5 + 1) / 6, abs=1e-5)


@pytest.mark.parametrize("task,z,terminates", [
    ("walk", 0.15, True), ("walk", 0.25, False), ("sit_simple", 0.45, True), ("pole", 0.55, False),
    ("balance_simple", 0.75, True),
])
def test_a_fallen_robot_terminates(task, z, terminates):
    env = make(task)
    qpos = np.asarray(env._keyframe, np.float64).copy()
    qpos[2] = z
    _, data = state(env, qpos)
    assert reward_of(env, data)[2] == terminates


def test_stair_terminates_when_the_torso_tips_over():
    env = make("stair")
    qpos = np.asarray(env._keyframe, np.float64).copy()
    qpos[3:7] = [np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]  # pitched 90 degrees: upright ~ 0
    d, data = state(env, qpos)
    assert Ref(env.mj_model, d).u < 0.1 and reward_of(env, data)[2]
    assert not reward_of(env, state(env)[1])[2]


# ----------------------------------------------------------------------------- task by task


def test_stand_reward_matches_the_reference():
    env = make("stand")
    d, data = random_state(env)
    ref = Ref(env.mj_model, d)
    reward, terms, _, _ = reward_of(env, data)
    assert terms["dont_move"] == pytest.approx(ref.D(), abs=1e-5)
    assert reward == pytest.approx(ref.C() * ref.S() * ref.D(), abs=1e-5)


def test_reach_reward_and_observation():
    env = make("reach")
    d, data = random_state(env)
    info = {"goal": jnp.asarray(d.site("left_hand").xpos + np.array([0.02, 0.0, 0.0]), jnp.float32)}
    reward, terms, terminated, _ = reward_of(env, data, info)
    pelvis_zz = d.body("pelvis").xmat.reshape(3, 3)[2, 2]
    robot_nv = env._robot_nv
    want = 5 * pelvis_zz - 1e-4 * np.sum(d.qvel[:robot_nv] ** 2) + 5 + 10  # 2 cm from the goal
    assert reward == pytest.approx(want, abs=1e-4) and not terminated
    assert terms["at_goal"] == 10.0 and terms["near_goal"] == 5.0
    info = {"goal": info["goal"] + jnp.asarray([0.5, 0.0, 0.0])}
    assert reward_of(env, data, info)[1]["at_goal"] == 0.0 and reward_of(env, data, info)[1]["near_goal"] == 5.0
    obs = np.asarray(env._observe(data, info))
    np.testing.assert_allclose(obs[-6:-3], d.site("left_hand").xpos, atol=1e-5)
    np.testing.assert_allclose(obs[-3:], np.asarray(info["goal"]))
    goals = np.stack([np.asarray(env.initial_info(jax.random.PRNGKey(i))["goal"]) for i in range(20)])
    assert (goals >= [-2, -2, 0.2]).all() and (goals <= [2, 2, 2]).all() and goals.std(0).min() > 0.3


def test_crawl_reward_matches_the_reference():
    env = make("crawl")
    d, data = random_state(env)
    ref = Ref(env.mj_model, d)
    reward, terms, terminated, _ = reward_of(env, data)
    low = min(tol(ref.imu[2], 0.6, 1.0, 1.0), tol(ref.h, 0.6, 1.0, 1.0))
    quat = tol(np.linalg.norm(d.body("pelvis").xquat - [0.75, 0, 0.65, 0]), 0, 0, 1.0)
    inside = float(-1 <= ref.imu[1] <= 1)
    want = (0.1 * ref.C() + 0.25 * low + 0.4 * ref.M(1.0) + 0.25 * quat) * inside
    assert reward == pytest.approx(want, abs=1e-5) and not terminated
    qpos = np.asarray(env._keyframe, np.float64).copy()
    qpos[1] = 1.5  # outside the tunnel's y range: nothing
    assert reward_of(env, state(env, qpos)[1])[0] == 0.0


def test_sit_reward_matches_the_reference():
    env = make("sit_simple")
    d, data = random_state(env)
    ref = Ref(env.mj_model, d)
    reward, _, _, _ = reward_of(env, data)
    x, y, z = d.qpos[:3]
    chair = d.body("chair").xpos
    want = (ref.C() * ref.D() * (0.5 * tol(z, 0.68, 0.72, 0.2)
                                 + 0.5 * tol(x - chair[0], -0.19, 0.19, 0.2) * tol(y - chair[1], 0, 0, 0.1))
            * tol(ref.u, 0.95, math.inf, 0.9, "linear", 0.0) * tol(ref.h - ref.imu[2], 0.35, 0.45, 0.3))
    assert reward == pytest.approx(want, abs=1e-5)


def test_sit_hard_reset_places_the_robot_around_the_free_chair():
    env = make("sit_hard")
    for i in range(10):
        qpos = np.asarray(env.reset_qpos(jax.random.PRNGKey(i)))
        assert 0.2 <= qpos[0] <= 0.4 and -0.15 <= qpos[1] <= 0.15
        yaw = 2 * np.arctan2(qpos[6], qpos[3])
        assert qpos[4] == 0.0 and qpos[5] == 0.0 and -1.8 <= yaw <= 1.8
        np.testing.assert_allclose(qpos[env._robot_nq:], [-0.25, 0, 0, 1, 0, 0, 0], atol=0.01)


def test_balance_reward_matches_the_reference_and_floor_contact_terminates():
    env = make("balance_hard")
    d, data = random_state(env, speed=0.1)
    ref = Ref(env.mj_model, d)
    reward, _, _, _ = reward_of(env, data)
    want = ref.C() * ref.D() * tol(ref.h, 2.02, math.inf, 0.4125) * tol(ref.u, 0.9, math.inf, 1.9, "linear", 0.0)
    assert reward == pytest.approx(want, abs=1e-5)
    assert not reward_of(env, state(env)[1])[2]  # standing on the board, the sphere on the floor
    qpos = np.asarray(env._keyframe, np.float64).copy()
    board = env._robot_nq
    qpos[board:board + 3] = [1.5, 0.0, 0.02]  # the board pushed off its sphere, lying on the floor
    assert reward_of(env, state(env, qpos)[1])[2]


def test_stair_reward_matches_the_reference():
    env = make("stair")
    d, data = random_state(env)
    ref = Ref(env.mj_model, d)
    reward, _, _, _ = reward_of(env, data)
    feet = d.site("left_foot").xpos[2], d.site("right_foot").xpos[2]
    want = (ref.C() * tol(ref.h - feet[0], 1.2, math.inf, 0.45) * tol(ref.h - feet[1], 1.2, math.inf, 0.45)
            * tol(ref.u, 0.5, math.inf, 1.9, "linear", 0.0) * ref.M(1.0))
    assert reward == pytest.approx(want, abs=1e-5)


def _touching(env, d, geoms):
    ids = {env.mj_model.geom(g).id for g in geoms}
    return any((c.geom1 in ids or c.geom2 in ids) and c.dist <= 0 for c in d.contact[: d.ncon])


def _pressed_against(env, geom: str, axis: int):
    """Robot keyframe moved along ``axis`` until its collision geoms overlap ``geom``."""
    m = env.mj_model
    target = m.geom(geom)
    qpos = np.asarray(env._keyframe, np.float64).copy()
    # Just past the geom's near face: the robot's widest collision geoms reach ~0.2 m out.
    qpos[axis] = target.pos[axis] - np.sign(target.pos[axis]) * (target.size[axis] + 0.15)
    return state(env, qpos)


def test_hurdle_wall_contact_multiplies_the_reward_by_a_tenth():
    env = make("hurdle")
    d, data = _pressed_against(env, "left_barrier_collision", axis=1)
    assert _touching(env, d, ["left_barrier_collision"])
    reward, terms, _, _ = reward_of(env, data)
    ref = Ref(env.mj_model, d)
    assert terms["wall"] == pytest.approx(0.1)
    assert reward == pytest.approx(0.1 * ref.C() * ref.S(upright=0.8) * ref.M(5.0), abs=1e-5)
    assert reward_of(env, state(env)[1])[1]["wall"] == 1.0


def test_hurdle_bars_are_not_penalised():
    env = make("hurdle")
    bar = env.mj_model.geom("hurdle_1")
    qpos = np.asarray(env._keyframe, np.float64).copy()
    qpos[0] = bar.pos[0]  # standing in the first bar
    d, data = state(env, qpos)
    assert _touching(env, d, ["hurdle_1"])
    assert reward_of(env, data)[1]["wall"] == 1.0


def test_pole_contact_multiplies_the_reward_by_a_tenth():
    env = make("pole")
    m = env.mj_model
    pole = m.geom(env.scene.penalty_geoms[0])
    qpos = np.asarray(env._keyframe, np.float64).copy()
    qpos[:2] = pole.pos[:2] - [0.0, 0.1]
    d, data = state(env, qpos)
    assert _touching(env, d, env.scene.penalty_geoms)
    ref = Ref(m, d)
    reward, terms, _, _ = reward_of(env, data)
    assert terms["pole"] == pytest.approx(0.1)
    assert reward == pytest.approx(0.1 * (0.5 * ref.C() * ref.S() + 0.5 * ref.M(0.5)), abs=1e-5)


def test_maze_pays_each_checkpoint_once_and_follows_its_direction():
    env = make("maze")
    info = env.initial_info(jax.random.PRNGKey(0))
    assert int(info["maze_stage"]) == 0
    d, data = state(env)  # at (0, 0): the first step reaches checkpoint 0
    reward, terms, _, info = reward_of(env, data, info)
    assert int(info["maze_stage"]) == 1 and terms["stage_bonus"] == 100.0
    np.testing.assert_array_equal(np.asarray(info["maze_direction"]), [1.0, 0.0])
    reward2, terms2, _, info2 = reward_of(env, data, info)
    assert int(info2["maze_stage"]) == 1 and terms2["stage_bonus"] == 0.0  # paid once
    assert reward == pytest.approx(reward2 + 100.0, abs=1e-4)

    ref = Ref(env.mj_model, d)
    follow = tol(ref.v[0] - 2.0, 0, 0, 1.0, "linear") * tol(ref.v[1], 0, 0, 1.0, "linear")
    proximity = tol(np.linalg.norm(np.array([3.0, 0.0]) - ref.imu[:2]), 0, 0, 1.0)
    want = 0.2 * ref.S() * ref.C() + 0.4 * (5 * follow + 1) / 6 + 0.4 * proximity
    assert reward2 == pytest.approx(want, abs=1e-5)

    # At (3, 0) in stage 1: advance to stage 2 (+200), now heading along +y.
    qpos = np.asarray(env._keyframe, np.float64).copy()
    qpos[:2] = [3.0, 0.1]
    _, terms3, _, info3 = reward_of(env, state(env, qpos)[1], info2)
    assert int(info3["maze_stage"]) == 2 and terms3["stage_bonus"] == 200.0
    np.testing.assert_array_equal(np.asarray(info3["maze_direction"]), [0.0, 1.0])


def test_maze_follow_term_reaches_zero_at_its_margin():
    """The original's maze.py passes value_at_margin=0 to both velocity tolerances: moving at
    1.5 m/s along the 2 m/s heading (half a margin short) earns 0.5, not the 0.55 of dm_control's
    default 0.1; standing still (two margins short) earns 0."""
    env = make("maze")
    info = env.initial_info(jax.random.PRNGKey(0))
    _, _, _, info = reward_of(env, state(env)[1], info)  # stage 1, heading +x
    qvel = np.zeros(env.mj_model.nv)
    qvel[0] = 1.5  # the free root's x velocity: the whole robot moves at 1.5 m/s
    d, data = state(env, qvel=qvel)
    ref = Ref(env.mj_model, d)
    assert ref.v[0] == pytest.approx(1.5, abs=1e-6)
    _, terms, _, _ = reward_of(env, data, info)
    follow = tol(ref.v[0] - 2.0, 0, 0, 1.0, "linear", 0.0) * tol(ref.v[1], 0, 0, 1.0, "linear", 0.0)
    assert follow == pytest.approx(0.5, abs=1e-5)
    assert terms["move"] == pytest.approx((5 * follow + 1) / 6, abs=1e-5)


@pytest.mark.slow
def test_the_training_auto_reset_leaves_out_the_kinematics_and_changes_no_number():
    """Every training step draws a fresh episode; with positions alone (no kinematics) it is a
    far smaller program, and the trajectory is the same bit for bit. h1 balance_hard: beside
    the robot's, the board's and the pivot's free-joint quaternions are normalized too;
    episodes of one step, so that every step keeps the fresh state."""
    name = "h1-balance_hard"
    fast, full = envs.make(name, episode_length=1), envs.make(name, episode_length=1)
    full._reset_data_for_step = full._reset_data  # the reference: every reset with kinematics
    m = fast.mj_model
    assert fast._quaternion_starts == tuple(m.joint(j).qposadr[0] + 3 for j in
                                            ("free_base", "free_stand_board", "free_rolling_pivot"))
    key = jax.random.PRNGKey(4)
    stablehlo_lines = lambda env: len(jax.jit(env.reset_for_step).lower(key).as_text().splitlines())  # noqa: E731
    assert stablehlo_lines(fast) < 0.5 * stablehlo_lines(full)

    def trajectory(env):
        batched = envs.wrap_for_training(env, 2)
        state = jax.jit(batched.reset)(key)
        step = jax.jit(batched.step)
        out = []
        for i in range(2):
            action = jax.random.uniform(jax.random.PRNGKey(10 + i), (2, env.action_size), minval=-1, maxval=1)
            state = step(state, action)
            assert bool(np.all(np.asarray(state.done)))  # each step ends its episode: the fresh state is kept
            out.append((state.obs, state.reward, state.data.qpos, state.data.qvel, state.info))
        return out

    for a, b in zip(jax.tree.leaves(trajectory(fast)), jax.tree.leaves(trajectory(full)), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
