"""Evaluation episodes (evaluation.py): the returns the training loop logs are those of the full
unroll the recordings play, and their loop stops once every episode has ended."""

import jax
import numpy as np
import pytest

import envs
from gem_mjx import agent, config, evaluation

EPISODES = 2


@pytest.mark.slow
def test_returns_equal_the_unrolled_episodes_and_stop_once_all_have_fallen():
    # The loop's logic does not depend on the algorithm: TD-MPC2's single-branch planner is the
    # cheapest to compile, and h1 (19 actuators) compiles in about half the time of h1hand (61;
    # 47 s against 81 for this test, cold, 2-core CPU, 2026-12-22). An untrained agent falls
    # well within 100 steps (2 s) of h1-stand.
    length = 100
    cfg = config.load(["preset=tiny", "algo=tdmpc2", "task=h1-stand"])
    env = envs.make("h1-stand", episode_length=length)
    model = agent.model_for(cfg, env.observation_size, env.action_size, env.can_terminate)
    state = agent.init_agent(jax.random.PRNGKey(0), model, cfg)
    key, discount = jax.random.PRNGKey(3), 0.99

    totals, played = jax.jit(lambda s, k: evaluation.returns(env, s, k, EPISODES, model, cfg, discount))(state, key)
    _, outs = jax.jit(lambda s, k: evaluation.unroll(env, s, k, EPISODES, model, cfg, discount))(state, key)

    alive = np.asarray(outs["alive"])  # [T, episodes]: running when the step was taken
    np.testing.assert_allclose(np.asarray(totals), np.asarray(outs["reward"]).sum(axis=0), rtol=1e-5, atol=1e-5)
    assert int(played) == np.flatnonzero(alive.any(axis=1)).max() + 1
    assert int(played) < length and not alive[-1].any()
