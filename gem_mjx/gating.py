"""Gated Planning Distillation (GEM-MPC, eq:bc_gating and eq:reg_gating), in log space.

A replayed planning target with planner action ``a_P`` passes its gate when

    (1/N) sum_i exp(Q(z, a_i) / lam)  <=  exp(Q(z, a_P) / lam),   a_i ~ policy(.|z),

evaluated as ``logsumexp(Q_i / lam) - log N <= Q_P / lam`` so that large values over a small
``lam`` never overflow. For the cloned policy pi_bc the samples come from pi_bc and Q is Q_bc;
for the regularization policy pi_reg they come from pi_reg and Q is Q_s. A target that fails
contributes zero loss and is left out of the mean (it does not dilute it).

This module owns the gates: the test (:func:`gate`), its evaluation on a batch
(:func:`passes`), the per-update counts and the rates of a log interval (:func:`rates`).

Beside each rate, three numbers say why a gate passes what it passes, free of its
temperature: ``plan_rank`` (the fraction of the N samples that Q values below the plan's
action: 0.5 where Q cannot tell the plan from the policy), ``plan_advantage`` (Q at the plan's
action minus the samples' mean Q, in reward units) and ``sample_spread`` (the std of Q over
the samples). With a temperature far below the spread the gate asks "Q at the plan is within
``lam * log N`` of the best sample", which passes about 1 / (N + 1) of the targets when the
plan ranks like a sample.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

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
# Per-target statistics of a gate's Q values, averaged over the targets of a log interval.
STATS = ("plan_rank", "plan_advantage", "sample_spread")


class GateResult(NamedTuple):
    """One gate on a batch: which targets pass, bool[T, B], and the statistics of the Q values
    it compared (:data:`STATS`), float[T, B] each; ``stats`` is None for an ungated policy."""

    passed: jax.Array
    stats: dict | None


def q_stats(q_samples, q_planner) -> dict:
    """:data:`STATS` per target from Q at N samples float[N, ...] and at the plan float[...]."""
    return {"plan_rank": jnp.mean((q_samples < q_planner).astype(jnp.float32), axis=0),
            "plan_advantage": q_planner - jnp.mean(q_samples, axis=0),
            "sample_spread": jnp.std(q_samples, axis=0)}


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
        :class:`GateResult`.
    """
    if spec is None:
        return GateResult(jnp.ones(mean.shape[:-1], bool), None)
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
    return GateResult(gate(q[1:], q[0], spec.lam), q_stats(q[1:], q[0]))


def count_metrics(role: str, result: GateResult, targets) -> dict:
    """An update's gate counts, ``gate_count/<role>_passed`` and ``gate_count/<role>_targets``,
    and the sums of its statistics over the targets (``gate_count/<role>_<stat>``): sums, not
    means, since an update whose batch holds no real plan (right after the seed phase) has
    none; :func:`rates` divides the sums of a log interval by its targets."""
    mask = targets.astype(jnp.float32)
    out = {f"{COUNT_PREFIX}{role}_passed": jnp.sum(result.passed.astype(jnp.float32) * mask),
           f"{COUNT_PREFIX}{role}_targets": jnp.sum(mask)}
    for name, value in (result.stats or {}).items():
        out[f"{COUNT_PREFIX}{role}_{name}"] = jnp.sum(value * mask)
    return out


def is_count(name: str) -> bool:
    return name.startswith(COUNT_PREFIX)


def _per_target(total, targets):
    return jnp.where(targets > 0, total / jnp.maximum(targets, 1), jnp.nan)


def rates(sums: dict) -> dict:
    """``gate/<role>_rate`` and ``gate/<role>_<stat>`` from sums over a log interval (leaves
    [...]): over its targets, so weighted by each update's targets; NaN (logged as null) where
    the interval had no target."""
    out = {}
    for role in ("bc", "reg"):
        if f"{COUNT_PREFIX}{role}_targets" in sums:
            targets = sums[f"{COUNT_PREFIX}{role}_targets"]
            out[f"gate/{role}_rate"] = _per_target(sums[f"{COUNT_PREFIX}{role}_passed"], targets)
            for name in STATS:
                if f"{COUNT_PREFIX}{role}_{name}" in sums:
                    out[f"gate/{role}_{name}"] = _per_target(sums[f"{COUNT_PREFIX}{role}_{name}"], targets)
    return out
