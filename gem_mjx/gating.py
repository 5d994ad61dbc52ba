"""Gated Planning Distillation (GEM-MPC, eq:bc_gating and eq:reg_gating), in log space.

A replayed planning target with planner action ``a_P`` passes its gate when

    (1/N) sum_i exp(Q(z, a_i) / lam)  <=  exp(Q(z, a_P) / lam),   a_i ~ policy(.|z),

evaluated as ``logsumexp(Q_i / lam) - log N <= Q_P / lam`` so that large values over a small
``lam`` never overflow. For the cloned policy pi_bc the samples come from pi_bc and Q is Q_bc;
for the regularization policy pi_reg they come from pi_reg and Q is Q_s. A target that fails
contributes zero loss and is left out of the mean (it does not dilute it).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def gate(q_samples, q_planner, lam: float):
    """Whether each target passes.

    Args:
        q_samples: float[N, ...] Q of N actions sampled from the current policy.
        q_planner: float[...] Q of the stored planner action (same heads as the samples).
        lam: temperature > 0.

    Returns:
        bool[...].
    """
    if lam <= 0:
        raise ValueError(f"gate temperature lam must be positive, got {lam}")
    num = q_samples.shape[0]
    expected = jax.nn.logsumexp(q_samples / lam, axis=0) - math.log(num)
    return expected <= q_planner / lam


def gated_mean(loss, passed, mask=None):
    """Mean of ``loss`` over the targets that passed (and are valid): float[]."""
    weight = passed.astype(loss.dtype)
    if mask is not None:
        weight = weight * mask
    return jnp.sum(loss * weight) / jnp.maximum(jnp.sum(weight), 1.0)


def gate_counts(passed, mask):
    """(targets that passed, valid targets), float[] each: summed over updates, their ratio is
    the gate rate of a log interval, weighted by targets (undefined while there are none)."""
    mask = mask.astype(jnp.float32)
    return jnp.sum(passed.astype(jnp.float32) * mask), jnp.sum(mask)


def gate_rate(passed, mask=None):
    """Fraction of valid targets that passed: float[] in [0, 1]."""
    passed = passed.astype(jnp.float32)
    if mask is None:
        return jnp.mean(passed)
    return jnp.sum(passed * mask) / jnp.maximum(jnp.sum(mask), 1.0)
