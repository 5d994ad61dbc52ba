"""The planner (planner.py, acting.py): MPPI on toy latent models with known optima, its refit
(eq:mppi_update) and trajectory value with the termination mask against float64 references,
the decentralized two-branch planner, and the world model as the planner sees it: GEM-MPC's
trajectory evaluation (eq:alg_evaluation) with both sampling policies' Q and the termination
head, branch selection, and bf16 matmuls in planning only."""

import dataclasses
import functools

import jax
import pytest
import jax.numpy as jnp
import numpy as np

from gem_mjx import acting, agent, planner, replay
from gem_mjx import config as config_lib
from gem_mjx.config import PlannerConfig
from gem_mjx.planner import LatentModel, estimate_value, plan, warm_start
from helpers.references import OBS, dist, encode, next_latent, np_heads, np_two_hot_inv, sample_action

A, H = 3, 3  # the toy problems' action size and horizon (A is also the tiny agents')
TARGET = jnp.array([0.6, -0.3, 0.1])


def quadratic_model(policy_action=None):
    """z is unused; reward -|a - TARGET|^2 at every step; the policy proposes noise."""

    def policy(z, key):
        if policy_action is not None:
            return jnp.broadcast_to(policy_action, (z.shape[0], A))
        return jax.random.uniform(key, (z.shape[0], A), minval=-1, maxval=1)

    return LatentModel(
        next=lambda z, a: z,
        reward=lambda z, a: -jnp.sum((a - TARGET) ** 2, axis=-1),
        policy=policy,
        terminal_value=lambda z, key: jnp.zeros(z.shape[0]),
    )


CFG = PlannerConfig(horizon=H, num_samples=256, iterations=6, num_elites=32, num_pi_trajs=8,
                    min_std=0.05, max_std=2.0, temperature=0.5)


def run(model, key, cfg=CFG, eval_mode=True, init_mean=None):
    init_mean = jnp.zeros((H, A)) if init_mean is None else init_mean
    return jax.jit(lambda k: plan(model, jnp.zeros(4), init_mean, k, cfg, A, 0.99, eval_mode=eval_mode))(key)


def test_mppi_finds_the_quadratic_optimum():
    for seed in range(3):
        # 9-dimensional problem (H x A), TD-MPC2's temperature, 6 iterations of 256 samples.
        result = run(quadratic_model(), jax.random.PRNGKey(seed))
        np.testing.assert_allclose(np.asarray(result.mean), np.broadcast_to(TARGET, (H, A)), atol=0.05)
        np.testing.assert_allclose(np.asarray(result.action), np.asarray(TARGET), atol=0.15)
        assert result.mean.shape == (H, A) and result.std.shape == (H, A)
        assert float(result.value) > -0.1 * H


def test_policy_trajectories_bias_the_plan():
    # A perfect policy proposal makes the optimum an elite from the first iteration.
    result = run(quadratic_model(policy_action=TARGET), jax.random.PRNGKey(0),
                 cfg=CFG.__class__(**{**CFG.__dict__, "iterations": 1}))
    np.testing.assert_allclose(float(result.value), 0.0, atol=1e-5)


def test_std_bounds_and_action_box():
    result = run(quadratic_model(), jax.random.PRNGKey(1), eval_mode=False)
    std = np.asarray(result.std)
    assert (std >= CFG.min_std - 1e-6).all() and (std <= CFG.max_std + 1e-6).all()
    assert (np.abs(np.asarray(result.action)) <= 1).all()


def test_estimate_value_against_direct_sum():
    model = LatentModel(
        next=lambda z, a: z + a.sum(-1, keepdims=True),
        reward=lambda z, a: z[:, 0] * a[:, 0],
        policy=lambda z, key: jnp.ones((z.shape[0], A)),
        terminal_value=lambda z, key: 2.0 * z[:, 0],
    )
    rng = np.random.default_rng(0)
    z = rng.normal(size=(5, 1))
    actions = rng.normal(size=(H, 5, A))
    gamma = 0.9
    expected, zz = np.zeros(5), z[:, 0].copy()
    for t in range(H):
        expected += gamma**t * zz * actions[t, :, 0]
        zz = zz + actions[t].sum(-1)
    expected += gamma**H * 2.0 * zz
    got = estimate_value(model, jnp.asarray(z, jnp.float32), jnp.asarray(actions, jnp.float32), gamma, jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-5, atol=1e-5)


def test_warm_start_shifts_and_resets():
    prev = jnp.arange(H * A, dtype=jnp.float32).reshape(H, A)
    shifted = np.asarray(warm_start(prev, jnp.bool_(False)))
    np.testing.assert_array_equal(shifted[:-1], np.asarray(prev[1:]))
    np.testing.assert_array_equal(shifted[-1], 0)
    np.testing.assert_array_equal(np.asarray(warm_start(prev, jnp.bool_(True))), 0)


def test_plan_is_random_only_through_its_key():
    a = run(quadratic_model(), jax.random.PRNGKey(3), eval_mode=False)
    b = run(quadratic_model(), jax.random.PRNGKey(3), eval_mode=False)
    c = run(quadratic_model(), jax.random.PRNGKey(4), eval_mode=False)
    np.testing.assert_array_equal(np.asarray(a.action), np.asarray(b.action))
    assert not np.allclose(np.asarray(a.action), np.asarray(c.action))


def test_unrolled_iterations_plan_the_same():
    scanned = run(quadratic_model(), jax.random.PRNGKey(5), eval_mode=False)
    unrolled = run(quadratic_model(), jax.random.PRNGKey(5), cfg=dataclasses.replace(CFG, unroll_iterations=True),
                   eval_mode=False)
    np.testing.assert_allclose(np.asarray(scanned.mean), np.asarray(unrolled.mean), atol=1e-5)
    np.testing.assert_allclose(np.asarray(scanned.action), np.asarray(unrolled.action), atol=1e-5)


def branched_quadratic(good_branch):
    """Branch ``good_branch``'s policy proposes TARGET; the other proposes the opposite corner."""

    def policy(z, key, branch):
        good = jnp.broadcast_to(TARGET, (z.shape[0], A))
        bad = jnp.broadcast_to(-jnp.sign(TARGET), (z.shape[0], A))
        return jnp.where(branch == good_branch, good, bad)

    from gem_mjx.planner import BranchedLatentModel

    return BranchedLatentModel(
        next=lambda z, a: z,
        reward=lambda z, a: -jnp.sum((a - TARGET) ** 2, axis=-1),
        policy=policy,
        terminal_value=lambda z, key: jnp.zeros(z.shape[0]),
    )


def run_decentralized(model, key, iterations=1, init_means=None, num_samples=64):
    from gem_mjx.planner import plan_decentralized

    cfg = dataclasses.replace(CFG, num_samples=num_samples)
    init_means = jnp.zeros((2, H, A)) if init_means is None else init_means
    return jax.jit(lambda k: plan_decentralized(model, jnp.zeros(4), init_means, k, cfg, A, 0.9, n_bias=4,
                                                elites_per_branch=8, eval_mode=True, iterations=iterations))(key)


@pytest.mark.parametrize("good_branch", [0, 1])
def test_decentralized_planner_selects_the_better_branch_and_returns_its_plan(good_branch):
    result = run_decentralized(branched_quadratic(good_branch), jax.random.PRNGKey(0))
    assert int(result.selected) == good_branch
    values = np.asarray(result.branch_values)
    # eq:alg_evaluation of each final mean, computed directly (terminal value 0 here).
    means = np.asarray(result.branch_means)
    direct = [-(0.9 ** np.arange(H) * ((means[b] - np.asarray(TARGET)) ** 2).sum(-1)).sum() for b in range(2)]
    np.testing.assert_allclose(values, direct, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(result.mean), means[good_branch])
    assert float(result.value) == pytest.approx(values[good_branch])
    assert result.mean.shape == (H, A) and result.std.shape == (H, A) and result.action.shape == (A,)


def test_branches_keep_independent_warm_starts():
    # Each branch refits only from its own warm start and its own policy's proposals: the
    # branch with the exact policy lands on TARGET, the other (bad policy, other warm start)
    # ends elsewhere.
    init = jnp.stack([jnp.broadcast_to(TARGET, (H, A)), -jnp.ones((H, A))])
    model = branched_quadratic(good_branch=1)  # branch 1's policy is good, branch 0's is bad
    result = run_decentralized(model, jax.random.PRNGKey(1), init_means=init)
    means = np.asarray(result.branch_means)
    assert np.abs(means[1] - np.asarray(TARGET)).max() < 0.2  # its policy proposals are exact
    assert not np.allclose(means[0], means[1], atol=1e-3)


# ----------------------------------------------------------------------------- eq:mppi_update


def test_mppi_refit_matches_a_float64_reference():
    rng = np.random.default_rng(0)
    cfg = PlannerConfig(num_elites=7, temperature=0.5, min_std=0.05, max_std=2.0)
    actions = rng.uniform(-1, 1, size=(3, 20, A))
    value = rng.normal(size=20) * 3
    mean, std, elite_actions, elite_value, score = planner.mppi_refit(
        jnp.asarray(actions, jnp.float32), jnp.asarray(value, jnp.float32), cfg)
    order = np.argsort(-value)[:7]
    w = np.exp(0.5 * (value[order] - value[order].max()))
    w /= w.sum()
    elites = actions[:, order]
    want_mean = (w[None, :, None] * elites).sum(1)
    # eq:mppi_update as written: the old mean plus the weighted deviations of the elites.
    old = rng.uniform(-1, 1, size=(3, A))
    np.testing.assert_allclose(old + (w[None, :, None] * (elites - old[:, None])).sum(1), want_mean, atol=1e-12)
    want_std = np.clip(np.sqrt((w[None, :, None] * (elites - want_mean[:, None]) ** 2).sum(1)), 0.05, 2.0)
    np.testing.assert_allclose(np.asarray(mean), want_mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(std), want_std, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(elite_value), value[order], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(score), w, rtol=1e-5)


# ----------------------------------------------------------------------------- termination in planning


def test_planning_stops_rewards_and_bootstrap_after_the_first_predicted_termination():
    # A toy latent model: z is a scalar that adds the action; reaching z > 1 terminates.
    rng = np.random.default_rng(1)
    gamma, h, b = 0.9, 4, 64
    z0 = rng.uniform(-1, 1, size=(b, 1))
    actions = rng.uniform(-0.8, 0.8, size=(h, b, 1))
    model = LatentModel(
        next=lambda z, a: z + a,
        reward=lambda z, a: 1.0 + z[:, 0] - a[:, 0] ** 2,
        policy=None,
        terminal_value=lambda z, key: 10.0 + 3.0 * z[:, 0],
        terminated=lambda z: (z[:, 0] > 1.0).astype(jnp.float32),
    )
    got = estimate_value(model, jnp.asarray(z0, jnp.float32), jnp.asarray(actions, jnp.float32), gamma,
                         jax.random.PRNGKey(0))
    want = np.zeros(b)
    for i in range(b):  # float64, one trajectory at a time
        z, alive = z0[i, 0], True
        for t in range(h):
            if alive:
                want[i] += gamma**t * (1.0 + z - actions[t, i, 0] ** 2)
            z = z + actions[t, i, 0]
            alive = alive and not z > 1.0
        if alive:
            want[i] += gamma**h * (10.0 + 3.0 * z)
    ended = want < 5.0  # some trajectories terminate, some do not
    assert 0 < ended.sum() < b
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)


# ----------------------------------------------------------------------------- eq:alg_evaluation on the world model


def _estimate_value(model, params, z0, actions, key):
    """The planner's value of ``actions`` from ``z0`` with the two-branch view of the model."""
    return jax.jit(lambda *args: planner.estimate_value(acting.branched_latent_model(model, params), *args))(
        z0, actions, 0.9, key)


@functools.partial(jax.jit, static_argnums=0)
def _bootstrap(model, params, z, key):
    """The two-branch terminal value at ``z``, without any termination mask."""
    return acting.branched_latent_model(model, params).terminal_value(z, key)


@functools.partial(jax.jit, static_argnums=0)
def _rollout_rewards_and_latents(model, params, z0, actions):
    """Per step: the model reward and the termination logit of the next latent; the last latent."""
    z, rewards, logits = z0, [], []
    for t in range(actions.shape[0]):
        rewards.append(model.reward(params, z, actions[t]))
        z = model.next(params, z, actions[t])
        logits.append(model.termination_logit(params, z) if model.termination else jnp.zeros(z.shape[0]))
    return jnp.stack(rewards), jnp.stack(logits), z


def test_trajectory_value_bootstraps_with_the_mean_of_both_sampling_policies_q(gem):
    cfg, model, state = gem
    rng = np.random.default_rng(11)
    params = state.params
    z0 = encode(model, params, jnp.asarray(rng.normal(size=(6, OBS)), jnp.float32))
    actions = jnp.asarray(rng.uniform(-1, 1, size=(cfg.planner.horizon, 6, A)), jnp.float32)
    key = jax.random.PRNGKey(11)
    got = _estimate_value(model, params, z0, actions, key)

    # Direct: discounted model rewards, then gamma^H / 2 (Q_s(z_H, a ~ pi_s) + Q_bc(z_H, a ~ pi_bc)),
    # each Q the mean of the same 2 random heads.
    reward_logits = jax.jit(lambda p, z, a: model.reward_logits(p, z, a))
    z, ret = z0, np.zeros(6)
    for t in range(cfg.planner.horizon):
        ret += 0.9**t * np_two_hot_inv(reward_logits(params, z, actions[t]), model.cfg)
        z = next_latent(model, params, z, actions[t])
    key_s, key_bc, key_q = jax.random.split(key, 3)
    a_s = sample_action(model, *dist(model, params, z, "s"), key_s).action
    a_bc = sample_action(model, *dist(model, params, z, "bc"), key_bc).action
    heads = jax.random.choice(key_q, model.cfg.num_q, (2,), replace=False)
    q_s = np_heads(model, params, z, a_s, heads, "s").mean(0)
    q_bc = np_heads(model, params, z, a_bc, heads, "bc").mean(0)
    want = ret + 0.9 ** cfg.planner.horizon * 0.5 * (q_s + q_bc)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-5)


def test_gem_trajectory_value_masks_with_the_termination_head(gem_term):
    """eq:alg_evaluation with the termination model, on the real network (branch scoring uses the
    same estimate): the head's > 0.5 decisions gate rewards and the two-Q bootstrap."""
    cfg, model, state = gem_term
    rng = np.random.default_rng(5)
    params = state.params
    z0 = encode(model, params, jnp.asarray(rng.normal(size=(32, OBS)), jnp.float32))
    actions = jnp.asarray(rng.uniform(-1, 1, size=(cfg.planner.horizon, 32, A)), jnp.float32)
    # Centre the head's logits at the second latent so that some rollouts terminate and some do not.
    _, logits, _ = _rollout_rewards_and_latents(model, params, z0, actions)
    head = params["termination_head"]
    head = {**head, "out": {**head["out"], "bias": head["out"]["bias"] - jnp.median(logits[1])}}
    params = {**params, "termination_head": head}
    key = jax.random.PRNGKey(5)
    got = np.asarray(_estimate_value(model, params, z0, actions, key))
    rewards, logits, z_last = (np.asarray(x, np.float64) for x in _rollout_rewards_and_latents(model, params, z0, actions))
    ret, alive = np.zeros(32), np.ones(32)
    for t in range(cfg.planner.horizon):
        ret += 0.9**t * alive * rewards[t]
        alive *= 1.0 - (1.0 / (1.0 + np.exp(-logits[t])) > 0.5)
    bootstrap = np.asarray(_bootstrap(model, params, jnp.asarray(z_last, jnp.float32), key), np.float64)
    want = ret + 0.9 ** cfg.planner.horizon * alive * bootstrap
    assert 0 < alive.sum() < 32
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def test_plan_acts_with_the_better_branch_and_returns_its_distribution(gem):
    cfg, model, state = gem
    z = encode(model, state.params, jnp.asarray(np.random.default_rng(2).normal(size=(8, OBS)), jnp.float32))
    init = jnp.zeros((8, 2, cfg.planner.horizon, A))
    result = jax.jit(lambda k: acting.plan_latents(state, z, init, k, model, cfg, 0.9))(jax.random.PRNGKey(2))
    values = np.asarray(result.branch_values)
    selected = np.asarray(result.selected)
    np.testing.assert_array_equal(selected, values.argmax(1))
    rows = np.arange(8)
    np.testing.assert_allclose(np.asarray(result.mean), np.asarray(result.branch_means)[rows, selected])
    np.testing.assert_allclose(np.asarray(result.value), values[rows, selected])
    assert (np.asarray(result.std) >= cfg.planner.min_std - 1e-6).all()


def test_plan_matmul_dtype_changes_planning_only():
    cfg = config_lib.validate(config_lib.load(["preset=tiny", "algo=gem", "plan_matmul_dtype=bfloat16"]))
    model = agent.model_for(cfg, 5, 3)
    state = jax.eval_shape(lambda k: agent.init_agent(k, model, cfg), jax.random.PRNGKey(0))
    obs, key = jnp.zeros((2, 5)), jax.random.PRNGKey(1)
    means = jnp.zeros((2, 2, cfg.planner.horizon, 3))
    act = jax.jit(lambda s, o: acting.act(s, o, means, jnp.ones(2, bool), key, model, cfg, 0.99).action)
    assert "bf16" in act.lower(state, obs).as_text()
    batch = jax.eval_shape(lambda: replay.sample(replay.init_replay(2, 20, 5, 3), key, 4, cfg.planner.horizon))
    update = jax.jit(lambda s, b: agent.update(s, b, key, model, cfg, 0.99)[0])
    assert "bf16" not in update.lower(state, batch).as_text()
    with pytest.raises(config_lib.ConfigError, match="planner.plan_matmul_dtype must be none, float32 or bfloat16"):
        config_lib.validate(config_lib.load(["preset=tiny", "plan_matmul_dtype=int8"]))
