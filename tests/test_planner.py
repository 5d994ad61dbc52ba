"""MPPI on toy latent models with known optima."""

import jax
import pytest
import jax.numpy as jnp
import numpy as np

from gem_mjx.config import PlannerConfig
from gem_mjx.planner import LatentModel, estimate_value, plan, warm_start

A, H = 3, 3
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
    import dataclasses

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
    import dataclasses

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
