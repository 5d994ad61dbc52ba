"""Losses of TD-MPC2 (each returns ``(loss, aux)``), with episode masks.

A masked step (``Batch.mask == 0``) contributes nothing: every per-step term is a mean over
the valid samples of that step, weighted by ``rho ** t`` (not normalized), as TD-MPC2 does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gem_mjx import math as gm
from gem_mjx.config import Config
from gem_mjx.replay import Batch
from gem_mjx.world_model import Model


def masked_mean(x, mask):
    """Mean of ``x`` over the samples where ``mask`` is 1 (0 when none is)."""
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def td_target(model: Model, params, target_qs, next_z, reward, terminated, key, discount: float, dropout_key=None):
    """reward + discount * (1 - terminated) * min of 2 random target Q heads at pi(next_z).

    Truncation is not termination: a truncated step bootstraps as usual.
    """
    key_pi, key_q = jax.random.split(key)
    action = model.sample_policy(params, next_z, key_pi).action
    q = model.q_value(params, next_z, action, key_q, "min", qs_params=target_qs, dropout_key=dropout_key)
    return reward + discount * (1.0 - terminated.astype(jnp.float32)) * q


def world_model_loss(model: Model, params, target_qs, batch: Batch, key, cfg: Config, discount: float):
    """Consistency + reward + value loss over an H-step latent rollout.

    Returns:
        (total, (zs, metrics)) with zs float[H+1, B, L] the rollout latents (for the policy).
    """
    c, o = model.cfg, cfg.optim
    horizon = batch.action.shape[0]
    key_td, key_td_drop, key_drop = jax.random.split(key, 3)
    next_z = jax.lax.stop_gradient(model.encode(params, batch.obs[1:]))
    td = jax.lax.stop_gradient(
        td_target(model, params, target_qs, next_z, batch.reward, batch.terminated, key_td, discount, key_td_drop)
    )
    z = model.encode(params, batch.obs[0])
    zs, consistency = [z], 0.0
    for t in range(horizon):
        z = model.next(params, z, batch.action[t])
        consistency = consistency + o.rho**t * masked_mean(jnp.mean((z - next_z[t]) ** 2, axis=-1), batch.mask[t])
        zs.append(z)
    zs = jnp.stack(zs)
    reward_logits = model.reward_logits(params, zs[:-1], batch.action)  # [H, B, bins]
    q_logits = model.q_logits(params, zs[:-1], batch.action, dropout_key=key_drop)  # [Q, H, B, bins]
    reward_ce = gm.soft_ce(reward_logits, batch.reward, c.num_bins, c.vmin, c.vmax)  # [H, B]
    value_ce = gm.soft_ce(q_logits, td[None], c.num_bins, c.vmin, c.vmax)  # [Q, H, B]
    weights = o.rho ** jnp.arange(horizon)
    reward_loss = sum(weights[t] * masked_mean(reward_ce[t], batch.mask[t]) for t in range(horizon))
    value_loss = sum(
        weights[t] * masked_mean(value_ce[q, t], batch.mask[t]) for t in range(horizon) for q in range(c.num_q)
    )
    consistency = consistency / horizon
    reward_loss = reward_loss / horizon
    value_loss = value_loss / (horizon * c.num_q)
    total = o.consistency_coef * consistency + o.reward_coef * reward_loss + o.value_coef * value_loss
    metrics = {
        "loss/consistency": consistency,
        "loss/reward": reward_loss,
        "loss/value": value_loss,
        "loss/world_model": total,
        "value/td_target": masked_mean(td, batch.mask),
    }
    return total, (zs, metrics)


def update_scale(scale, q, tau: float):
    """Running 5-95 percentile range of Q over the batch (clamped at 1), lerped by ``tau``."""
    q = jax.lax.stop_gradient(q)
    value = jnp.maximum(gm.percentile(q, 95) - gm.percentile(q, 5), 1.0)
    return scale + tau * (value - scale)


def policy_loss(model: Model, params, zs, mask, scale, key, cfg: Config):
    """TD-MPC2's max-entropy policy loss on the (detached) rollout latents.

    Q is the mean of 2 random heads with the Q parameters detached (gradients reach the
    policy through the action only), scaled by the running percentile range updated first
    on ``Q(z_0)``.

    Returns:
        (loss, (new_scale, metrics)).
    """
    o = cfg.optim
    key_pi, key_q, key_drop = jax.random.split(key, 3)
    zs = jax.lax.stop_gradient(zs)
    sample = model.sample_policy(params, zs, key_pi)
    frozen = {**params, "qs": jax.lax.stop_gradient(params["qs"])}
    q = model.q_value(frozen, zs, sample.action, key_q, "avg", dropout_key=key_drop)  # [H+1, B]
    new_scale = update_scale(scale, q[0], o.tau)
    q_scaled = q / new_scale
    valid = jnp.concatenate([jnp.ones_like(mask[:1]), mask], axis=0)  # z_0 is always an observed state
    weights = o.rho ** jnp.arange(zs.shape[0])
    per_step = -(o.entropy_coef * sample.scaled_entropy + q_scaled)
    loss = jnp.mean(jnp.stack([weights[t] * masked_mean(per_step[t], valid[t]) for t in range(zs.shape[0])]))
    metrics = {
        "loss/pi": loss,
        "pi/entropy": masked_mean(-sample.log_prob, valid),
        "pi/scaled_entropy": masked_mean(sample.scaled_entropy, valid),
        "pi/scale": new_scale,
        "pi/log_std": jnp.mean(sample.log_std),
        "value/q": masked_mean(q, valid),
    }
    return loss, (new_scale, metrics)


# ----------------------------------------------------------------------------- PO-MPC / GEM-MPC


def regularized_td_target(reward, terminated, q_next, log_pi_next, log_reg_next, discount: float, lam: float):
    """Soft Bellman target of the KL-regularized Q (eq:pompc_regQ_update).

    ``r + discount * (1 - terminated) * (Q(z', a') - lam * (log pi_s(a'|z') - log pi_reg(a'|z')))``
    with ``a' ~ pi_s(.|z')``; all arguments are float[...] of the same shape.
    """
    soft_value = q_next - lam * (log_pi_next - log_reg_next)
    return reward + discount * (1.0 - terminated.astype(jnp.float32)) * soft_value


def forward_kl_to_plan(plan_mean, plan_std, mean, log_std):
    """KL(pi_P || pi) of diagonal Gaussians (eq:fkl_loss, pi_reg): covers the planner's support."""
    return gm.gaussian_kl(plan_mean, jnp.log(plan_std), mean, log_std)


def reverse_kl_to_plan(plan_mean, plan_std, mean, log_std):
    """KL(pi || pi_P) of diagonal Gaussians (eq:rkl_loss, pi_bc): concentrates on the planner's mode."""
    return gm.gaussian_kl(mean, log_std, plan_mean, jnp.log(plan_std))
