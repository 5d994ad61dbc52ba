"""Gated Planning Distillation (gating.py) against float64 references: the gate test
(eq:bc_gating, eq:reg_gating) on given values and on the real networks as the update
evaluates it, the masking the distillation losses use, and the rates of a log interval."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gem_mjx import gating, losses
from helpers.references import OBS, A, dist, encode, np_heads


def reference_gate(q_samples, q_planner, lam):
    q_samples = np.asarray(q_samples, np.float64)
    lhs = np.log(np.mean(np.exp(q_samples / lam), axis=0))  # float64: fine at these scales
    return lhs <= np.asarray(q_planner, np.float64) / lam


@pytest.mark.parametrize("lam", [2.0, 0.5, 10.0])
def test_gate_matches_direct_formula(lam):
    rng = np.random.default_rng(0)
    q = rng.normal(scale=3, size=(16, 500))
    q_p = rng.normal(scale=3, size=500) + 1.0
    got = np.asarray(gating.gate(jnp.asarray(q, jnp.float32), jnp.asarray(q_p, jnp.float32), lam))
    want = reference_gate(q, q_p, lam)
    close_calls = np.abs(np.log(np.mean(np.exp(q / lam), 0)) - q_p / lam) < 1e-5
    assert (got == want)[~close_calls].all()
    assert 0 < got.mean() < 1


def test_gate_is_stable_for_large_q_over_small_lambda():
    # exp(500 / 0.5) overflows float64 and float32; the log-space gate does not.
    q = jnp.array([[500.0, 500.0], [499.0, 510.0], [498.0, 480.0]])
    q_p = jnp.array([499.9, 505.0])
    lam = 0.5
    passed = np.asarray(gating.gate(q, q_p, lam))
    # Column 0: logmeanexp(q/lam) = 1000 + log((1 + e^-2 + e^-4)/3) ~ 998.98 <= 999.8: passes.
    # Column 1: 1020 + log((e^-20 + 1 + e^-60)/3) ~ 1018.9 > 1010: fails.
    np.testing.assert_array_equal(passed, [True, False])
    with np.errstate(over="ignore"):
        assert np.isinf(np.exp(np.float64(500.0) / lam))  # what a raw-exp gate would compute


def test_equal_values_pass_and_better_planner_actions_pass():
    q = jnp.full((8, 3), 2.0)
    np.testing.assert_array_equal(np.asarray(gating.gate(q, jnp.full(3, 2.0), 2.0)), True)
    np.testing.assert_array_equal(np.asarray(gating.gate(q, jnp.array([1.9, 2.1, 3.0]), 2.0)), [False, True, True])
    with pytest.raises(ValueError, match="must be positive"):
        gating.gate(q, jnp.zeros(3), 0.0)


def test_a_plan_that_ranks_like_a_sample_passes_one_in_n_plus_1_or_one_in_2_by_temperature():
    # What the logged statistics read (gating.py's docstring, docs/results.md): a plan whose Q is
    # drawn like the N samples' (plan rank 0.5) passes about 1/(N + 1) of the time at a
    # temperature far below Q's spread (the gate is "within lam * log N of the best sample"),
    # and about half the time far above it (the gate is "above the samples' mean").
    rng = np.random.default_rng(4)
    n, targets = 16, 40000
    q = jnp.asarray(rng.normal(size=(n + 1, targets)), jnp.float32)  # spread 1; row 0 the plan
    stats = gating.q_stats(q[1:], q[0])
    assert float(jnp.mean(stats["plan_rank"])) == pytest.approx(0.5, abs=0.01)
    assert float(jnp.mean(stats["sample_spread"])) == pytest.approx(1.0, abs=0.05)
    cold = float(jnp.mean(gating.gate(q[1:], q[0], 0.01)))
    assert 1 / (n + 1) - 0.005 < cold < 1 / (n + 1) + 0.015, cold
    warm = float(jnp.mean(gating.gate(q[1:], q[0], 100.0)))
    assert warm == pytest.approx(0.5, abs=0.015), warm


def test_failing_targets_do_not_dilute_the_distillation_mean():
    # The masking the distillation losses use: per step, the mean over the targets that are
    # valid (inside the episode and a real plan) and passed; a step where none did adds 0.
    rng = np.random.default_rng(1)
    per_step = rng.normal(size=(3, 6))
    passed = rng.uniform(size=(3, 6)) < 0.5
    targets = (rng.uniform(size=(3, 6)) < 0.7).astype(np.float64)
    passed[2] = False
    got = float(losses.rho_mean(jnp.asarray(per_step, jnp.float32), jnp.asarray(passed * targets, jnp.float32), 0.5))
    w = passed * targets
    want = np.mean([0.5**t * ((per_step[t] * w[t]).sum() / w[t].sum() if w[t].sum() else 0.0) for t in range(3)])
    assert got == pytest.approx(want, rel=1e-5)


def test_gate_rates_weight_the_updates_of_a_log_interval_by_their_targets():
    # Two updates: 1 of 4 targets passed, then 3 of 3; the interval's rate is 4 / 7, not the
    # mean of 1/4 and 1. An update with no target (seed-phase rows only) adds nothing, and an
    # interval without any target has no rate (NaN, logged as null).
    # The statistics average the same way: over the interval's targets.
    def result(passed, rank):
        rank = jnp.asarray(rank, jnp.float32)
        return gating.GateResult(jnp.array(passed), {"plan_rank": rank, "plan_advantage": 2 * rank,
                                                      "sample_spread": rank + 1})

    first = gating.count_metrics("bc", result([True, False, False, False, True], [0.5, 0.0, 0.0, 0.25, 9.0]),
                                 jnp.array([1, 1, 1, 1, 0]))
    second = gating.count_metrics("bc", result([True, True, True], [1.0, 1.0, 0.75]), jnp.array([1.0, 1.0, 1.0]))
    empty = gating.count_metrics("bc", result([True, True], [1.0, 1.0]), jnp.zeros(2))
    assert all(gating.is_count(name) for name in first)
    sums = {k: first[k] + second[k] + empty[k] for k in first}
    rates = gating.rates(sums)
    assert float(rates["gate/bc_rate"]) == pytest.approx(4 / 7)
    assert float(rates["gate/bc_plan_rank"]) == pytest.approx(3.5 / 7)
    assert float(rates["gate/bc_plan_advantage"]) == pytest.approx(7 / 7)
    assert float(rates["gate/bc_sample_spread"]) == pytest.approx(10.5 / 7)
    assert np.isnan(float(gating.rates(empty)["gate/bc_rate"]))
    assert np.isnan(float(gating.rates(empty)["gate/bc_plan_rank"]))
    assert "gate/reg_rate" not in rates
    # An ungated policy (no Q evaluated) has counts but no statistics.
    ungated = gating.rates(gating.count_metrics("reg", gating.GateResult(jnp.ones(3, bool), None), jnp.ones(3)))
    assert set(ungated) == {"gate/reg_rate"} and float(ungated["gate/reg_rate"]) == 1.0


@pytest.mark.parametrize("role,large", [("bc", False), ("s", True)])
def test_gate_of_the_update_matches_a_float64_reference(gem, role, large):
    cfg, model, state = gem
    rng = np.random.default_rng(9)
    params = state.params
    z = encode(model, params, jnp.asarray(rng.normal(size=(2, 16, OBS)), jnp.float32))
    planner_action = jnp.asarray(rng.uniform(-1, 1, size=(2, 16, A)), jnp.float32)
    mean, log_std = dist(model, params, z, "bc" if role == "bc" else "reg")
    key, num = jax.random.PRNGKey(9), 6

    key_sample, key_q = jax.random.split(key)
    eps = np.asarray(jax.random.normal(key_sample, (num,) + mean.shape), np.float64)
    samples = np.tanh(np.asarray(mean, np.float64) + np.exp(np.asarray(log_std, np.float64)) * eps)
    heads = jax.random.choice(key_q, model.cfg.num_q, (2,), replace=False)
    q_p = np_heads(model, params, z, planner_action, heads, role).mean(0)
    q_i = np.stack([np_heads(model, params, z, jnp.asarray(samples[i], jnp.float32), heads, role).mean(0)
                    for i in range(num)])
    # large: Q / lam reaches 400, where exp overflows float32 (max about e^88) but not float64.
    lam = np.abs(np.concatenate([q_i.ravel(), q_p.ravel()])).max() / 400 if large else 2.0
    with np.errstate(over="raise"):
        lhs = np.mean(np.exp(q_i / lam), axis=0)
        rhs = np.exp(q_p / lam)
    want = lhs <= rhs
    passes = jax.jit(lambda *args: gating.passes(model, params, *args, role, gating.Gate(num, float(lam)), key))
    result = passes(z, planner_action, mean, log_std)
    got = np.asarray(result.passed)
    # The gate's statistics against the same float64 values; a sample within float32 rounding
    # of the plan's Q may rank either way.
    stats = {name: np.asarray(value, np.float64) for name, value in result.stats.items()}
    near_ties = (np.abs(q_i - q_p) <= 1e-5 * np.maximum(1.0, np.abs(q_p))).sum(0)
    assert (np.abs(stats["plan_rank"] - (q_i < q_p).mean(0)) <= near_ties / num + 1e-7).all()
    assert 0 < stats["plan_rank"].mean() < 1
    scale = np.abs(q_i).max() + 1.0
    np.testing.assert_allclose(stats["plan_advantage"], q_p - q_i.mean(0), atol=1e-5 * scale)
    np.testing.assert_allclose(stats["sample_spread"], q_i.std(0), atol=1e-5 * scale)
    margin = np.abs(np.log(lhs) - np.log(rhs))
    decided = margin > 1e-3 * max(1.0, float(np.abs(q_p).max() / lam))  # float32 vs float64: leave ties out
    assert decided.mean() > 0.9
    np.testing.assert_array_equal(got[decided], want[decided])
    if large:
        assert np.abs(q_i / lam).max() > 88
    assert 0 < want.mean() < 1
