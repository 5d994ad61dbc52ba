"""Losses of TD-MPC2 (each returns ``(loss, aux)``), with episode masks.

A masked step (``Batch.mask == 0``) contributes nothing: every per-step term is a mean over
the valid samples of that step, weighted by ``rho ** t`` (not normalized), as TD-MPC2 does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gem_mjx import gating
from gem_mjx import math as gm
from gem_mjx.config import Config, bc_gate_lambda, is_tdmpc2
from gem_mjx.replay import Batch
from gem_mjx.world_model import Model


def masked_mean(x, mask):
    """Mean of ``x`` over the samples where ``mask`` is 1 (0 when none is)."""
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def td_target(model: Model, params, target_qs, next_z, reward, terminated, key, discount: float):
    """reward + discount * (1 - terminated) * min of 2 random target Q heads at pi(next_z).

    Target Qs run without dropout, as TD-MPC2 evaluates them. Truncation is not
    termination: a truncated step bootstraps as usual.
    """
    key_pi, key_q = jax.random.split(key)
    action = model.sample_policy(params, next_z, key_pi).action
    q = model.q_value(params, next_z, action, key_q, "min", qs_params=target_qs)
    return reward + discount * (1.0 - terminated.astype(jnp.float32)) * q


def kl_weight(cfg: Config, action_dim: int) -> float:
    """The coefficient of a KL (or log-ratio) summed over the action: ``kl_coef / action_dim``.

    ``agent.kl_coef`` is lambda per action dimension, in reward units: pi_s's objective is
    ``Q - kl_coef * mean_d KL_d``, so the regularization does not grow with the action
    dimension (61 on h1hand). The soft target and the reg gate use this same coefficient of
    the summed KL, as eq:pompc_regQ_update and eq:KLRL_elbo require.
    """
    return cfg.agent.kl_coef / action_dim


def soft_td_targets(model: Model, params, target_qs, next_z, reward, terminated, key, cfg: Config, discount: float):
    """TD targets of every Q ensemble of a PO-MPC / GEM-MPC variant: float[G, ...].

    ``Q_s`` (KL-regularized pi_s) bootstraps on eq:pompc_regQ_update with ``a' ~ pi_s`` and
    the fixed coefficient :func:`kl_weight` in reward units: no running scale enters the
    target, so the spread of Q cannot feed back into its own penalty. The log-ratio of pi_s
    and pi_reg at a squashed sample equals that of their pre-squash Gaussians (the tanh
    Jacobian cancels). ``Q_bc`` bootstraps on its own policy's action, as TD-MPC2's Q does.
    Each takes the min of 2 random target heads, without dropout.
    """
    key_pi, key_q = jax.random.split(key)
    means, log_stds = model.policy_dists(params, next_z)  # [P, H, B, A]
    actions, log_ratios = [], []
    for role, k in zip(model.q_roles, jax.random.split(key_pi, len(model.q_roles))):
        i = model.policy_index(role)
        sample = model.sample_from(means[i], log_stds[i], k)
        actions.append(sample.action)
        if role == "s" and "reg" in model.policy_roles:
            j = model.policy_index("reg")
            log_pi = gm.gaussian_log_density(sample.gaussian_sample, means[i], log_stds[i])
            log_reg = gm.gaussian_log_density(sample.gaussian_sample, means[j], log_stds[j])
            log_ratios.append(log_pi - log_reg)
        else:
            log_ratios.append(jnp.zeros(reward.shape))
    q = jnp.min(model.q_pair(params, next_z, jnp.stack(actions), key_q, target_qs), axis=1)  # [G, H, B]
    weight = kl_weight(cfg, model.action_dim)
    lam = jnp.array([weight if role == "s" else 0.0 for role in model.q_roles]).reshape((-1,) + (1,) * reward.ndim)
    return regularized_td_target(reward[None], terminated[None], q, jnp.stack(log_ratios), 0.0, discount, lam)


def termination_loss(logits, terminated, mask):
    """TD-MPC2's binary cross-entropy of the termination head: float[].

    ``logits`` float[H, B] at the rollout latents z_1..z_H, ``terminated`` bool[H, B]; a mean
    over the valid samples of each step, then over steps (no rho weighting, as TD-MPC2).
    """
    target = terminated.astype(jnp.float32)
    bce = jnp.maximum(logits, 0.0) - logits * target + jnp.log1p(jnp.exp(-jnp.abs(logits)))
    return jnp.mean(jnp.stack([masked_mean(bce[t], mask[t]) for t in range(logits.shape[0])]))


def world_model_loss(model: Model, params, target_qs, batch: Batch, key, cfg: Config, discount: float):
    """Consistency + reward + value (+ termination) loss over an H-step latent rollout.

    TD-MPC2 (one Q ensemble) uses :func:`td_target`; PO-MPC / GEM-MPC variants use
    :func:`soft_td_targets` for each of their ensembles. With two ensembles (Q_s and Q_bc)
    the value loss is their mean: the encoder and the dynamics get TD-MPC2's value weight,
    not twice it, while each ensemble's own heads see only their own loss (Adam makes their
    step independent of the factor).

    Returns:
        (total, (zs, metrics)) with zs float[H+1, B, L] the rollout latents (for the policy).
    """
    c, o = model.cfg, cfg.optim
    horizon = batch.action.shape[0]
    key_td, key_drop = jax.random.split(key)
    next_z = jax.lax.stop_gradient(model.encode(params, batch.obs[1:]))
    if is_tdmpc2(cfg):
        td = td_target(model, params, target_qs, next_z, batch.reward, batch.terminated, key_td, discount)
        td = jax.lax.stop_gradient(td)[None]  # [1, H, B]
    else:
        td = jax.lax.stop_gradient(soft_td_targets(
            model, params, target_qs, next_z, batch.reward, batch.terminated, key_td, cfg, discount
        ))  # [G, H, B]
    z = model.encode(params, batch.obs[0])
    zs, consistency = [z], 0.0
    for t in range(horizon):
        z = model.next(params, z, batch.action[t])
        consistency = consistency + o.rho**t * masked_mean(jnp.mean((z - next_z[t]) ** 2, axis=-1), batch.mask[t])
        zs.append(z)
    zs = jnp.stack(zs)
    reward_logits = model.reward_logits(params, zs[:-1], batch.action)  # [H, B, bins]
    q_logits = model.q_logits(params, zs[:-1], batch.action, dropout_key=key_drop)  # [G*Q, H, B, bins]
    reward_ce = gm.soft_ce(reward_logits, batch.reward, c.num_bins, c.vmin, c.vmax)  # [H, B]
    weights = o.rho ** jnp.arange(horizon)
    reward_loss = sum(weights[t] * masked_mean(reward_ce[t], batch.mask[t]) for t in range(horizon)) / horizon
    consistency = consistency / horizon
    metrics = {"loss/consistency": consistency, "loss/reward": reward_loss}
    value_total = 0.0
    for g, role in enumerate(model.q_roles):
        heads = q_logits[g * c.num_q:(g + 1) * c.num_q] if len(model.q_roles) > 1 else q_logits
        value_ce = gm.soft_ce(heads, td[g][None], c.num_bins, c.vmin, c.vmax)  # [Q, H, B]
        value_loss = sum(
            weights[t] * masked_mean(value_ce[q, t], batch.mask[t]) for t in range(horizon) for q in range(c.num_q)
        )
        value_loss = value_loss / (horizon * c.num_q)
        value_total = value_total + value_loss / len(model.q_roles)
        suffix = "" if role == "s" else f"_{role}"
        metrics[f"loss/value{suffix}"] = value_loss
        metrics[f"value/td_target{suffix}"] = masked_mean(td[g], batch.mask)
    total = o.consistency_coef * consistency + o.reward_coef * reward_loss + o.value_coef * value_total
    if model.termination:
        # Predicted from the rollout's own latents z_1..z_H (not detached), as TD-MPC2 does.
        term_loss = termination_loss(model.termination_logit(params, zs[1:]), batch.terminated, batch.mask)
        total = total + o.termination_coef * term_loss
        metrics["loss/termination"] = term_loss
    metrics["loss/world_model"] = total
    return total, (zs, metrics)


def update_scale(scale, values, tau: float, valid=None):
    """Running 5-95 percentile range of ``values`` float[B] (clamped at 1), lerped by ``tau``.

    ``valid`` bool[B] leaves samples out; with none valid the scale stays as it is.
    """
    values = jax.lax.stop_gradient(values)
    if valid is None:
        value = gm.percentile(values, 95) - gm.percentile(values, 5)
    else:
        masked = jnp.where(valid, values, jnp.nan)
        value = jnp.nanpercentile(masked, 95) - jnp.nanpercentile(masked, 5)
        value = jnp.where(jnp.any(valid), value, scale)
    return scale + tau * (jnp.maximum(value, 1.0) - scale)


def policy_loss(model: Model, params, zs, mask, scale, key, cfg: Config):
    """TD-MPC2's max-entropy policy loss on the (detached) rollout latents.

    Q is the mean of 2 random heads with the Q parameters detached (gradients reach the
    policy through the action only), scaled by the running percentile range updated first
    on ``Q(z_0)``.

    Returns:
        (loss, (new running scales {"scale"}, metrics)).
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
    return loss, ({"scale": new_scale}, metrics)


# ----------------------------------------------------------------------------- PO-MPC / GEM-MPC


def regularized_td_target(reward, terminated, q_next, log_pi_next, log_reg_next, discount: float, lam: float):
    """Soft Bellman target of the KL-regularized Q (eq:pompc_regQ_update).

    ``r + discount * (1 - terminated) * (Q(z', a') - lam * (log pi_s(a'|z') - log pi_reg(a'|z')))``
    with ``a' ~ pi_s(.|z')`` and log-densities summed over the action; all arguments are
    float[...] of the same shape (``lam``: the coefficient of the summed log-ratio).
    """
    soft_value = q_next - lam * (log_pi_next - log_reg_next)
    return reward + discount * (1.0 - terminated.astype(jnp.float32)) * soft_value


def forward_kl_to_plan(plan_mean, plan_std, mean, log_std):
    """KL(pi_P || pi) of diagonal Gaussians (eq:fkl_loss, pi_reg), mean over the action: covers
    the planner's support."""
    return gm.gaussian_kl(plan_mean, jnp.log(plan_std), mean, log_std) / mean.shape[-1]


def reverse_kl_to_plan(plan_mean, plan_std, mean, log_std):
    """KL(pi || pi_P) of diagonal Gaussians (eq:rkl_loss, pi_bc), mean over the action:
    concentrates on the planner's mode."""
    return gm.gaussian_kl(mean, log_std, plan_mean, jnp.log(plan_std)) / mean.shape[-1]


# Planner means are clipped into this before atanh: tanh(3.8) = 0.999.
_PLAN_MEAN_LIMIT = 0.999


def plan_to_presquash(plan_mean, plan_std, log_std_min: float, log_std_max: float):
    """A stored planning distribution N(mean, std) over actions, in the policies' pre-squash space.

    A policy acts with ``tanh(u)``, u ~ N(mu, sigma); the planner's Gaussian lives in action
    space. KL divergence is invariant under the bijection tanh, so both KLs to the plan are
    taken between pre-squash Gaussians. The plan's mean maps to ``atanh(mean)``; its std to
    the half-width of the one-std interval ``[mean - std, mean + std]`` mapped through atanh
    (both ends clipped to +-0.999). That is the linearized ``std / (1 - mean^2)`` for a narrow
    plan inside the box, and stays bounded (by atanh(0.999) = 3.8) for a plan at an action
    bound, where the linearization grows without limit. The log std is clipped to the
    policies' own range, so a policy can always match it.

    Returns:
        (mean float[..., A], log_std float[..., A]).
    """
    clip = lambda x: jnp.clip(x, -_PLAN_MEAN_LIMIT, _PLAN_MEAN_LIMIT)  # noqa: E731
    half_width = 0.5 * (jnp.arctanh(clip(plan_mean + plan_std)) - jnp.arctanh(clip(plan_mean - plan_std)))
    log_std = jnp.log(jnp.maximum(half_width, 1e-6))
    return jnp.arctanh(clip(plan_mean)), jnp.clip(log_std, log_std_min, log_std_max)


def _rho_mean(per_step, weight, rho: float):
    """(1/T) sum_t rho^t * (mean of per_step[t] over the samples with weight[t] = 1): float[]."""
    return jnp.mean(jnp.stack([rho**t * masked_mean(per_step[t], weight[t]) for t in range(per_step.shape[0])]))


def _gate_passes(model: Model, frozen, z, planner_action, mean, log_std, num: int, role: str, lam: float, key,
                 shared_latent_q: bool = False):
    """eq:bc_gating / eq:reg_gating per target: ``num`` samples of N(mean, log_std) (squashed)
    against the planner action, under the same 2 random heads of ensemble ``role``, with
    temperature ``lam`` on raw Q."""
    key_sample, key_q = jax.random.split(key)
    mean, log_std = jax.lax.stop_gradient(mean), jax.lax.stop_gradient(log_std)
    shape = (num,) + mean.shape
    samples = jnp.tanh(mean + jnp.exp(log_std) * jax.random.normal(key_sample, shape))
    actions = jnp.concatenate([planner_action[None], samples], axis=0)  # [1 + N, T, B, A]
    if shared_latent_q:  # the 1 + N actions share each latent: its part of Q's first layer runs once
        q = model.q_pair_at_actions(frozen, z, actions[None], key_q, roles=(role,))[0]
    else:
        q = model.q_pair(frozen, jnp.broadcast_to(z, (num + 1,) + z.shape), actions[None], key_q, roles=(role,))[0]
    q = jax.lax.stop_gradient(jnp.mean(q, axis=0))  # [1 + N, T, B]
    return gating.gate(q[1:], q[0], lam)


def _gate_metrics(role: str, passed, targets) -> dict:
    """Counts, not a rate: an update whose batch holds no real plan (right after the seed
    phase) has no rate, and the train loop's log interval divides the sums."""
    passed_count, target_count = gating.gate_counts(passed, targets)
    return {f"gate_count/{role}_passed": passed_count, f"gate_count/{role}_targets": target_count}


def sampling_policy_losses(model: Model, params, zs, batch: Batch, scales: dict, key, cfg: Config):
    """Policy losses of the PO-MPC / GEM-MPC / BMPC variants on the (detached) rollout latents.

    Every KL is a mean over the action's dimensions (see :func:`kl_weight`).

    - pi_s (eq:pompc_policy_update): maximize ``(Q_s(z, a) - kl_coef * KL(pi_s || pi_reg)) / scale``
      with a ~ pi_s, over the H+1 latents; pi_reg is detached in this term. ``scale`` (Q's
      running 5-95 percentile range) only sets the step size: it multiplies the whole
      objective, so it does not move the optimum or the balance of Q and KL.
    - pi_reg (eq:fkl_loss): KL(pi_P || pi_reg) to the stored plans of the H transitions,
      gated by eq:reg_gating (raw Q_s, N_reg samples of pi_reg, temperature :func:`kl_weight`).
    - pi_bc (eq:rkl_loss): KL(pi_bc || pi_P) (or the forward KL, ``bc_divergence``), gated by
      eq:bc_gating (raw Q_bc, N_bc samples of pi_bc, lambda = 1 / planner temperature);
      with ``agent.bc_kl_scale`` (BMPC) divided by its own running 5-95 percentile range.

    Each term is a rho^t-weighted mean over steps of a mean over the targets that are valid
    (inside the episode, and a real plan: ``batch.planned``) and passed their gate: a failing
    target contributes zero loss and does not dilute the mean.

    Args:
        scales: the running scales ``{"scale": Q's, "kl_scale": pi_bc's KL's}``, float[] each.

    Returns:
        (loss, (new scales, metrics)).
    """
    a, g, o, c = cfg.agent, cfg.gating, cfg.optim, model.cfg
    roles, horizon = model.policy_roles, batch.action.shape[0]
    zs = jax.lax.stop_gradient(zs)
    z_t = zs[:horizon]  # the latents the stored plans were made at
    valid = jnp.concatenate([jnp.ones_like(batch.mask[:1]), batch.mask], axis=0)
    frozen = {**params, "qs": jax.lax.stop_gradient(params["qs"])}
    means, log_stds = model.policy_dists(params, zs)  # [P, H+1, B, A]
    plan_mu, plan_log_std = plan_to_presquash(batch.plan_mean, batch.plan_std, c.log_std_min, c.log_std_max)
    plan_sigma = jnp.exp(plan_log_std)
    # Only real plans are distilled: seed-phase random actions have no planning distribution.
    targets = batch.mask * batch.planned
    keys = iter(jax.random.split(key, 8))
    loss, metrics, new_scales = 0.0, {}, dict(scales)

    if "s" in roles:
        i, j = model.policy_index("s"), model.policy_index("reg")
        sample = model.sample_from(means[i], log_stds[i], next(keys))
        q = model.q_value(frozen, zs, sample.action, next(keys), "avg", dropout_key=next(keys), role="s")  # [H+1, B]
        new_scales["scale"] = update_scale(scales["scale"], q[0], o.tau)
        kl = gm.gaussian_kl(means[i], log_stds[i], jax.lax.stop_gradient(means[j]),
                            jax.lax.stop_gradient(log_stds[j])) / model.action_dim
        loss_s = _rho_mean(-(q - a.kl_coef * kl) / new_scales["scale"], valid, o.rho)

        fkl = forward_kl_to_plan(plan_mu, plan_sigma, means[j, :horizon], log_stds[j, :horizon])  # [H, B]
        if g.gate_reg:
            passed = _gate_passes(model, frozen, z_t, batch.plan_mean, means[j, :horizon], log_stds[j, :horizon],
                                  g.n_reg, "s", kl_weight(cfg, model.action_dim), next(keys), g.shared_latent_q)
        else:
            passed = jnp.ones(fkl.shape, bool)
        loss_reg = _rho_mean(fkl, passed * targets, o.rho)
        loss = loss + loss_s + a.reg_coef * loss_reg
        metrics.update({
            "loss/pi": loss_s,
            "loss/pi_reg": loss_reg,
            "kl/pi_s_reg": masked_mean(kl, valid),
            "kl/reg_plan": masked_mean(fkl, targets),
            **_gate_metrics("reg", passed, targets),
            "pi/scale": new_scales["scale"],
            "pi/log_std": jnp.mean(log_stds[i]),
            "pi_reg/log_std": jnp.mean(log_stds[j]),
            "value/q": masked_mean(q, valid),
        })

    if "bc" in roles:
        k = model.policy_index("bc")
        mean_bc, log_std_bc = means[k, :horizon], log_stds[k, :horizon]
        if a.bc_divergence == "reverse":
            kl_bc = reverse_kl_to_plan(plan_mu, plan_sigma, mean_bc, log_std_bc)
        else:
            kl_bc = forward_kl_to_plan(plan_mu, plan_sigma, mean_bc, log_std_bc)
        per_step = kl_bc
        if a.bc_kl_scale:
            new_scales["kl_scale"] = update_scale(scales["kl_scale"], kl_bc[0], o.tau, valid=targets[0] > 0)
            per_step = per_step / new_scales["kl_scale"]
            metrics["pi_bc/kl_scale"] = new_scales["kl_scale"]
        if a.bc_entropy_coef > 0:
            per_step = per_step - a.bc_entropy_coef * model.sample_from(mean_bc, log_std_bc, next(keys)).scaled_entropy
        if g.gate_bc:
            passed = _gate_passes(model, frozen, z_t, batch.plan_mean, mean_bc, log_std_bc, g.n_bc, "bc",
                                  bc_gate_lambda(cfg), next(keys), shared_latent_q=g.shared_latent_q)
        else:
            passed = jnp.ones(kl_bc.shape, bool)
        loss_bc = _rho_mean(per_step, passed * targets, o.rho)
        loss = loss + a.bc_coef * loss_bc
        metrics.update({
            "loss/pi_bc": loss_bc,
            "kl/bc_plan": masked_mean(kl_bc, targets),
            **_gate_metrics("bc", passed, targets),
            "pi_bc/log_std": jnp.mean(log_stds[k]),
        })
    metrics["loss/policies"] = loss
    return loss, (new_scales, metrics)
