"""Gated Planning Distillation (GEM-MPC, eq:bc_gating and eq:reg_gating), in log space.

A replayed planning target with planner action ``a_P`` passes its gate when

    (1/N) sum_i exp(Q(z, a_i) / lam)  <=  exp(Q(z, a_P) / lam),   a_i ~ policy(.|z),

evaluated as ``logsumexp(Q_i / lam) - log N <= Q_P / lam`` so that large values over a small
``lam`` never overflow. For the cloned policy pi_bc the samples come from pi_bc and Q is Q_bc;
for the regularization policy pi_reg they come from pi_reg and Q is Q_s. A target that fails
contributes zero loss and is left out of the mean (it does not dilute it).

This module owns the gates: the test (:func:`gate`), its evaluation on a batch
(:func:`passes`), the per-update counts and the rates of a log interval (:func:`rates`).
"""

from __future__ import annotations

import dataclasses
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


COUNT_PREFIX = "gate_count/"


@dataclasses.dataclass(frozen=True)
class Gate:
    """One gate's settings: ``num`` policy samples, temperature ``lam`` on raw Q, and whether
    Q's first layer shares each latent's part over the 1 + num actions (``share_latent``)."""

    num: int
    lam: float
    share_latent: bool = False


def passes(model, params, z, planner_action, mean, log_std, role: str, spec: Gate | None, key):
    """eq:bc_gating / eq:reg_gating per target: ``spec.num`` samples of tanh(N(mean, std))
    against the planner action, under the same 2 random heads of Q ensemble ``role`` (the
    mean of the two), with ``params``' Q parameters and every input detached.

    Args:
        z: float[T, B, L] the latents the plans were made at; planner_action, mean, log_std:
            float[T, B, A] (the policy's pre-squash distribution).
        spec: the gate's settings; None passes every target.

    Returns:
        bool[T, B].
    """
    if spec is None:
        return jnp.ones(mean.shape[:-1], bool)
    key_sample, key_q = jax.random.split(key)
    mean, log_std = jax.lax.stop_gradient(mean), jax.lax.stop_gradient(log_std)
    samples = jnp.tanh(mean + jnp.exp(log_std) * jax.random.normal(key_sample, (spec.num,) + mean.shape))
    actions = jnp.concatenate([planner_action[None], samples], axis=0)  # [1 + N, T, B, A]
    if spec.share_latent:
        q = model.q(params, z, actions[None], key_q, "avg", roles=(role,), share_latent=True)[0]
    else:
        q = model.q(params, jnp.broadcast_to(z, (spec.num + 1,) + z.shape), actions[None], key_q, "avg",
                    roles=(role,))[0]
    q = jax.lax.stop_gradient(q)  # [1 + N, T, B]
    return gate(q[1:], q[0], spec.lam)


def count_metrics(role: str, passed, targets) -> dict:
    """An update's gate counts, ``gate_count/<role>_passed`` and ``gate_count/<role>_targets``:
    counts, not a rate, since an update whose batch holds no real plan (right after the seed
    phase) has no rate; :func:`rates` divides the sums of a log interval."""
    mask = targets.astype(jnp.float32)
    return {f"{COUNT_PREFIX}{role}_passed": jnp.sum(passed.astype(jnp.float32) * mask),
            f"{COUNT_PREFIX}{role}_targets": jnp.sum(mask)}


def is_count(name: str) -> bool:
    return name.startswith(COUNT_PREFIX)


def rates(sums: dict) -> dict:
    """``gate/<role>_rate`` from counts summed over a log interval (leaves [...]): passed over
    targets, weighted by targets; NaN (logged as null) where the interval had no target."""
    out = {}
    for role in ("bc", "reg"):
        if f"{COUNT_PREFIX}{role}_targets" in sums:
            passed, targets = sums[f"{COUNT_PREFIX}{role}_passed"], sums[f"{COUNT_PREFIX}{role}_targets"]
            out[f"gate/{role}_rate"] = jnp.where(targets > 0, passed / jnp.maximum(targets, 1), jnp.nan)
    return out
