"""PO-MPC / GEM-MPC loss terms against float64 references (first pieces of the GEM-MPC issue)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gem_mjx import losses

RNG = np.random.default_rng(0)


def test_regularized_td_target_matches_the_soft_bellman_formula():
    shape = (3, 7)
    r, q, lp, lr = (RNG.normal(size=shape) for _ in range(4))
    term = RNG.uniform(size=shape) < 0.3
    got = losses.regularized_td_target(*(jnp.asarray(x, jnp.float32) for x in (r,)), jnp.asarray(term),
                                       jnp.asarray(q, jnp.float32), jnp.asarray(lp, jnp.float32),
                                       jnp.asarray(lr, jnp.float32), 0.99, 0.7)
    want = r + 0.99 * (1 - term) * (q - 0.7 * (lp - lr))
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)


def mc_kl(mp, sp, mq, sq, n=400_000):
    """Monte Carlo KL(N(mp, sp) || N(mq, sq)) in float64, one dimension."""
    x = np.random.default_rng(1).normal(mp, sp, size=n)
    logp = -0.5 * ((x - mp) / sp) ** 2 - np.log(sp)
    logq = -0.5 * ((x - mq) / sq) ** 2 - np.log(sq)
    return np.mean(logp - logq)


def test_forward_and_reverse_kl_agree_with_monte_carlo():
    mp, sp, mq, sq = 0.3, 0.5, -0.2, 0.9
    fwd = float(losses.forward_kl_to_plan(jnp.array([mp]), jnp.array([sp]), jnp.array([mq]), jnp.log(jnp.array([sq]))))
    rev = float(losses.reverse_kl_to_plan(jnp.array([mp]), jnp.array([sp]), jnp.array([mq]), jnp.log(jnp.array([sq]))))
    assert fwd == pytest.approx(mc_kl(mp, sp, mq, sq), abs=5e-3)
    assert rev == pytest.approx(mc_kl(mq, sq, mp, sp), abs=5e-3)


def test_kl_gradients_pull_the_policy_toward_the_plan():
    plan_mean, plan_std = jnp.array([0.5]), jnp.array([0.2])
    mean, log_std = jnp.array([-0.5]), jnp.log(jnp.array([1.0]))
    def grads(kl, m, s):
        return jax.grad(lambda m, s: kl(plan_mean, plan_std, m, s).sum(), argnums=(0, 1))(m, s)

    for kl in (losses.forward_kl_to_plan, losses.reverse_kl_to_plan):
        g_mean, _ = grads(kl, mean, log_std)
        assert float(g_mean[0]) < 0  # descending moves the mean up, toward 0.5
        _, g_log_std = grads(kl, plan_mean, log_std)
        assert float(g_log_std[0]) > 0  # at the right mean, both shrink the too-wide std toward 0.2
    # Far from the plan (mean gap 1 > std 0.2 of the plan), the forward KL widens the policy to
    # cover the plan (d/dlog_std = 1 - (0.04 + 1) / 1 < 0) and the reverse KL narrows it.
    assert float(grads(losses.forward_kl_to_plan, mean, log_std)[1][0]) == pytest.approx(-0.04, abs=1e-5)
    assert float(grads(losses.reverse_kl_to_plan, mean, log_std)[1][0]) == pytest.approx(-1 + 1 / 0.04, rel=1e-4)
    # Mode covering vs mode seeking: with a too-narrow policy the forward KL punishes harder.
    narrow = jnp.log(jnp.array([0.05]))
    fwd = float(losses.forward_kl_to_plan(plan_mean, plan_std, plan_mean, narrow)[()])
    rev = float(losses.reverse_kl_to_plan(plan_mean, plan_std, plan_mean, narrow)[()])
    assert fwd > rev
