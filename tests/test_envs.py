"""Every registered environment: shapes, finiteness, rewards, truncation, auto-reset, tracing.

One jitted rollout per task (session-scoped) feeds all the checks; episodes are shortened
to EPISODE steps so that truncation and auto-reset happen inside a short scan.
"""

import dataclasses
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs

NUM_ENVS = 2
EPISODE = 4
STEPS = 9  # crosses two episode boundaries (after steps 4 and 8)


@dataclasses.dataclass
class Rollout:
    env: object
    initial: object  # batched State after reset
    states: object  # State stacked over time: leaves [STEPS, NUM_ENVS, ...]
    actions: np.ndarray
    traces: int


def _rollout(name):
    env = envs.make(name, episode_length=EPISODE)
    batched = envs.wrap_for_training(env, NUM_ENVS)
    traces = {"count": 0}

    def run(state, key):
        traces["count"] += 1

        def body(state, key):
            action = jax.random.uniform(key, (NUM_ENVS, env.action_size), minval=-1.0, maxval=1.0)
            state = batched.step(state, action)
            return state, (state, action)

        return jax.lax.scan(body, state, jax.random.split(key, STEPS))

    run = jax.jit(run)
    initial = jax.device_put(jax.jit(batched.reset)(jax.random.PRNGKey(0)))
    final, (states, actions) = run(initial, jax.random.PRNGKey(1))
    # A second call on the returned carry must hit the compiled function (no retrace).
    run(final, jax.random.PRNGKey(2))
    jax.block_until_ready(final)
    return Rollout(env, initial, states, np.asarray(actions), traces["count"])


_CACHE = {}


def _cached_rollout(name):
    if name not in _CACHE:
        _CACHE[name] = _rollout(name)
    return _CACHE[name]


# HumanoidBench tasks have their own compiled checks (tests/test_humanoidbench_physics.py).
DMC_TASKS = [n for n in envs.names() if n.split("-")[0] not in ("h1", "h1hand")]


# The humanoid's rollouts compile for about a minute each, cartpole's for 40 s: outside the fast
# loop but for cartpole-balance and pendulum-swingup (cartpole-swingup is the same model).
_FAST_TASKS = ("cartpole-balance", "pendulum-swingup")


@pytest.fixture(params=[t if t in _FAST_TASKS else pytest.param(t, marks=pytest.mark.slow) for t in DMC_TASKS],
                scope="session")
def rollout(request):
    return _cached_rollout(request.param)


def test_registry_lists_the_six_first_tasks():
    assert set(envs.names()) >= {
        "cartpole-balance", "cartpole-swingup", "pendulum-swingup",
        "humanoid-stand", "humanoid-walk", "humanoid-run",
    }


def test_unknown_task_and_override_errors_list_valid_ones():
    with pytest.raises(ValueError, match=r"unknown task 'nope'; valid tasks: cartpole-balance, "):
        envs.make("nope")
    with pytest.raises(ValueError, match=r"unknown override 'colour' for task 'cartpole-swingup'; valid overrides: episode_length"):
        envs.make("cartpole-swingup", colour="red")


def test_shapes_and_dtypes(rollout):
    env, s = rollout.env, rollout.states
    obs_size = env.observation_size
    assert s.obs.shape == (STEPS, NUM_ENVS, obs_size) and s.obs.dtype == jnp.float32
    assert rollout.initial.obs.shape == (NUM_ENVS, obs_size)
    assert s.reward.shape == (STEPS, NUM_ENVS) and s.reward.dtype == jnp.float32
    assert s.done.shape == (STEPS, NUM_ENVS) and s.done.dtype == jnp.bool_
    assert s.info["final_obs"].shape == (STEPS, NUM_ENVS, obs_size)
    assert rollout.actions.shape == (STEPS, NUM_ENVS, env.action_size)
    assert env.dt > 0 and env.episode_length == EPISODE
    for key, value in s.metrics.items():
        assert key.startswith("reward/") and value.shape == (STEPS, NUM_ENVS)


def test_values_are_finite(rollout):
    s = rollout.states
    for leaf in jax.tree.leaves((s.obs, s.reward, s.metrics, s.info["final_obs"], s.data.qpos, s.data.qvel)):
        assert np.isfinite(np.asarray(leaf)).all()


def test_rewards_in_range(rollout):
    lo, hi = rollout.env.reward_range
    reward = np.asarray(rollout.states.reward)
    assert (reward >= lo - 1e-5).all() and (reward <= hi + 1e-5).all()
    assert reward.std() > 0 or reward.max() == 0  # the reward actually depends on the state


def test_truncation_at_episode_length(rollout):
    info = rollout.states.info
    steps_taken = np.arange(1, STEPS + 1)[:, None].repeat(NUM_ENVS, 1)
    expected_trunc = (steps_taken % EPISODE) == 0
    terminated = np.asarray(info["terminated"])
    assert not terminated.any()  # DM Control tasks never terminate
    np.testing.assert_array_equal(np.asarray(info["truncated"]), expected_trunc)
    np.testing.assert_array_equal(np.asarray(rollout.states.done), expected_trunc)
    # Step counters restart with the new episode; final_steps holds the finished length.
    np.testing.assert_array_equal(np.asarray(info["steps"]), np.where(expected_trunc, 0, steps_taken % EPISODE))
    np.testing.assert_array_equal(np.asarray(info["final_steps"])[expected_trunc], EPISODE)


def test_final_return_is_the_sum_of_episode_rewards(rollout):
    reward = np.asarray(rollout.states.reward)
    final_return = np.asarray(rollout.states.info["final_return"])
    np.testing.assert_allclose(final_return[EPISODE - 1], reward[:EPISODE].sum(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(final_return[2 * EPISODE - 1], reward[EPISODE:2 * EPISODE].sum(0), rtol=1e-5, atol=1e-5)


def test_auto_reset_draws_a_fresh_initial_state(rollout):
    obs = np.asarray(rollout.states.obs)
    final_obs = np.asarray(rollout.states.info["final_obs"])
    start_0 = np.asarray(rollout.initial.obs)
    start_1 = obs[EPISODE - 1]  # first obs of episode 2 (after the reset at step 4)
    start_2 = obs[2 * EPISODE - 1]
    for a, b in ((start_0, start_1), (start_1, start_2), (start_0, start_2)):
        assert not np.allclose(a, b), "auto-reset reused an initial state"
    assert not np.allclose(start_1[0], start_1[1]), "the envs of a batch started identically"
    # final_obs differs from obs exactly at resets.
    reset_steps = np.asarray(rollout.states.done)
    assert not np.allclose(final_obs[reset_steps], obs[reset_steps])
    np.testing.assert_array_equal(final_obs[~reset_steps], obs[~reset_steps])


def test_step_is_traced_once_over_a_multi_step_scan(rollout):
    assert rollout.traces == 1


def test_actions_outside_the_box_are_clipped():
    env = envs.make("pendulum-swingup")
    ctrl = env.action_to_ctrl(jnp.array([5.0]))
    np.testing.assert_allclose(ctrl, env.mj_model.actuator_ctrlrange[:, 1])
    ctrl = env.action_to_ctrl(jnp.array([0.0]))
    np.testing.assert_allclose(ctrl, env.mj_model.actuator_ctrlrange.mean(1))


# Trajectories recorded from the code before the tasks became brax environments (issue 60),
# for the same keys and random actions as ``_rollout``: 9 steps of 2 envs, two auto-resets.
# XLA:CPU's numbers depend on the compile flags (conftest.py's) and the CPU's kernels, so
# record again, on the machine that runs the suite, only from code known to be right (last:
# 2026-12-25 for the suite's new XLA flag, from code that matched the first recording bit for
# bit under the old flags; 5 of the 7 tasks moved in the last bit, e.g. 7e-9 in cartpole):
#     GEM_MJX_RECORD_TRAJECTORIES=1 python -m pytest -n 0 tests/test_envs.py -k bit_identical -m ""
TRAJECTORIES = Path(__file__).parent / "data" / "env_trajectories.npz"
_INFO_KEYS = ("terminated", "truncated", "steps", "final_obs", "final_return", "final_steps")


def _trajectory_arrays(name) -> dict[str, np.ndarray]:
    r = _cached_rollout(name)
    s = r.states
    arrays = {"initial_obs": r.initial.obs, "obs": s.obs, "reward": s.reward, "done": s.done,
              "qpos": s.data.qpos, "qvel": s.data.qvel, **{f"info/{k}": s.info[k] for k in _INFO_KEYS},
              **{f"metrics/{k}": v for k, v in s.metrics.items()}}
    return {f"{name}:{k}": np.asarray(v) for k, v in arrays.items()}


@pytest.mark.parametrize("name", [pytest.param(n, marks=() if n in _FAST_TASKS else pytest.mark.slow)
                                  for n in (*DMC_TASKS, "h1-walk")])
def test_trajectories_are_bit_identical_to_the_recorded_ones(name):
    arrays = _trajectory_arrays(name)
    if os.environ.get("GEM_MJX_RECORD_TRAJECTORIES"):
        kept = dict(np.load(TRAJECTORIES)) if TRAJECTORIES.exists() else {}
        kept = {k: v for k, v in kept.items() if not k.startswith(f"{name}:")}
        np.savez_compressed(TRAJECTORIES, **kept, **arrays)
        pytest.skip(f"recorded {name} into {TRAJECTORIES}")
    recorded = np.load(TRAJECTORIES)
    assert sorted(k for k in recorded.files if k.startswith(f"{name}:")) == sorted(arrays)
    for key, value in arrays.items():
        assert value.dtype == recorded[key].dtype, key
        np.testing.assert_array_equal(value, recorded[key], err_msg=key, strict=True)
