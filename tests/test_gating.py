"""Gates of Gated Planning Distillation against a float64 reference (eq:bc_gating, eq:reg_gating)."""

import numpy as np
import jax.numpy as jnp
import pytest

from gem_mjx import gating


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


def test_failing_targets_do_not_dilute_the_mean():
    loss = jnp.array([1.0, 2.0, 3.0, 4.0])
    passed = jnp.array([True, False, True, False])
    assert float(gating.gated_mean(loss, passed)) == pytest.approx(2.0)
    mask = jnp.array([1.0, 1.0, 0.0, 1.0])
    assert float(gating.gated_mean(loss, passed, mask)) == pytest.approx(1.0)
    assert float(gating.gated_mean(loss, jnp.zeros(4, bool))) == 0.0
    assert float(gating.gate_rate(passed)) == pytest.approx(0.5)
    assert float(gating.gate_rate(passed, mask)) == pytest.approx(1 / 3)
