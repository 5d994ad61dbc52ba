"""Losses of every variant, each a pure function of a few scalars (``(loss, aux)`` returned).

- :func:`world_model_loss`: consistency, reward, value (one soft TD target per Q ensemble)
  and termination, over an H-step latent rollout;
- :func:`pi_s_loss`: the planning policy pi_s, maximizing Q with an entropy bonus (TD-MPC2)
  or with a KL pull to its prior pi_reg (PO-MPC, GEM-MPC);
- :func:`pi_reg_loss` and :func:`pi_bc_loss`: distillation of the stored plans, over the
  targets their gates passed (:func:`gating.passes`, run by the agent).

The policy losses take the policies' distributions as arguments: the agent evaluates every
policy in one ensemble call rather than one call per loss.

TD-MPC2 is the case with one policy and no prior: its TD target is the soft target with a
zero log-ratio. A masked step (``Batch.mask == 0``) contributes nothing: every per-step term
is a mean over the valid samples of that step, weighted by ``rho ** t`` (not normalized), as
TD-MPC2 does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gem_mjx import gating
from gem_mjx import math as gm
from gem_mjx.replay import Batch
from gem_mjx.world_model import WorldModel


def masked_mean(x, mask):
    """Mean of ``x`` over the samples where ``mask`` is 1 (0 when none is)."""
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def rho_mean(per_step, weight, rho: float):
    """(1/T) sum_t rho^t * (mean of per_step[t] over the samples with weight[t] = 1): float[]."""
    return jnp.mean(jnp.stack([rho**t * masked_mean(per_step[t], weight[t]) for t in range(per_step.shape[0])]))


def regularized_td_target(reward, terminated, q_next, log_pi_next, log_reg_next, discount: float, lam):
    """Soft Bellman target of the KL-regularized Q (eq:pompc_regQ_update).

    ``r + discount * (1 - terminated) * (Q(z', a') - lam * (log pi_s(a'|z') - log pi_reg(a'|z')))``
    with ``a' ~ pi_s(.|z')`` and log-densities summed over the action; all arguments are
    float[...] of the same shape (``lam``: the coefficient of the summed log-ratio). Truncation
    is not termination: a truncated step bootstraps as usual.
    """
    soft_value = q_next - lam * (log_pi_next - log_reg_next)
    return reward + discount * (1.0 - terminated.astype(jnp.float32)) * soft_value


def td_targets(model: WorldModel, params, target_qs, next_z, reward, terminated, key, discount: float,
               kl_weight: float):
    """TD targets of every Q ensemble, float[G, ...], and the soft penalty of ``Q_s``'s.

    Each ensemble bootstraps on its own policy's action a' (``Q_s`` on pi_s, ``Q_bc`` on
    pi_bc) with the min of 2 random target heads, without dropout (as TD-MPC2 evaluates its
    target Qs). ``Q_s`` of a KL-regularized pi_s (a ``reg`` policy exists) subtracts
    ``kl_weight`` times the log-ratio of pi_s and pi_reg at a' (eq:pompc_regQ_update): a fixed
    coefficient in reward units, so no running scale of Q feeds back into its own target. The
    log-ratio at a squashed sample equals that of the pre-squash Gaussians (the tanh Jacobian
    cancels). Every other ensemble (TD-MPC2's included) has a zero log-ratio.

    Returns:
        (targets, penalty): ``penalty`` float[...] is ``kl_weight`` times that log-ratio, what
        ``Q_s``'s target subtracts per step before the discount (None without a KL-regularized
        ``Q_s``): Q_s is a soft value, so this is what separates it from a return.
    """
    key_pi, key_q = jax.random.split(key)
    means, log_stds = model.pi(params, next_z)  # [P, H, B, A]
    actions, log_ratios, lams, penalty = [], [], [], None
    for role, k in zip(model.q_roles, jax.random.split(key_pi, len(model.q_roles))):
        i = model.policy_index(role)
        sample = model.sample(means[i], log_stds[i], k)
        actions.append(sample.action)
        if role == "s" and "reg" in model.policy_roles:
            j = model.policy_index("reg")
            log_pi = gm.gaussian_log_density(sample.gaussian_sample, means[i], log_stds[i])
            log_reg = gm.gaussian_log_density(sample.gaussian_sample, means[j], log_stds[j])
            log_ratios.append(log_pi - log_reg)
            lams.append(kl_weight)
            penalty = kl_weight * log_ratios[-1]
        else:
            log_ratios.append(jnp.zeros(reward.shape))
            lams.append(0.0)
    q = model.q(params, next_z, jnp.stack(actions), key_q, "min", target=target_qs)  # [G, H, B]
    lam = jnp.array(lams).reshape((-1,) + (1,) * reward.ndim)
    return regularized_td_target(reward[None], terminated[None], q, jnp.stack(log_ratios), 0.0, discount, lam), penalty


def termination_loss(logits, terminated, mask):
    """TD-MPC2's binary cross-entropy of the termination head: float[].

    ``logits`` float[H, B] at the rollout latents z_1..z_H, ``terminated`` bool[H, B]; a mean
    over the valid samples of each step, then over steps (no rho weighting, as TD-MPC2).
    """
    target = terminated.astype(jnp.float32)
    bce = jnp.maximum(logits, 0.0) - logits * target + jnp.log1p(jnp.exp(-jnp.abs(logits)))
    return jnp.mean(jnp.stack([masked_mean(bce[t], mask[t]) for t in range(logits.shape[0])]))


def world_model_loss(model: WorldModel, params, target_qs, batch: Batch, key, *, discount: float, kl_weight: float,
                     rho: float, consistency_coef: float, reward_coef: float, value_coef: float,
                     termination_coef: float, bootstrap_terminations: bool = False):
    """Consistency + reward + value (+ termination) loss over an H-step latent rollout.

    ``bootstrap_terminations``: the TD targets ignore ``terminated`` (HumanoidBench's TD-MPC2,
    bmpc-jax); the termination head, where there is one, still learns from it.
    With two Q ensembles (Q_s and Q_bc) the value loss is their mean: the encoder and the
    dynamics get TD-MPC2's value weight, not twice it, while each ensemble's own heads see
    only their own loss (Adam makes their step independent of the factor).

    Returns:
        (total, (zs, metrics)) with zs float[H+1, B, L] the rollout latents (for the policies).
    """
    c = model.cfg
    key_td, key_drop = jax.random.split(key)
    next_z = jax.lax.stop_gradient(model.encode(params, batch.obs[1:]))
    cut = jnp.zeros_like(batch.terminated) if bootstrap_terminations else batch.terminated
    td, penalty = jax.lax.stop_gradient(td_targets(model, params, target_qs, next_z, batch.reward, cut, key_td,
                                                   discount, kl_weight))  # [G, H, B], [H, B] or None
    zs, consistency = _latent_rollout(model, params, batch, next_z, rho)
    reward_ce = gm.soft_ce(model.reward_logits(params, zs[:-1], batch.action), batch.reward, c.num_bins, c.vmin,
                           c.vmax)  # [H, B]
    reward_loss = rho_mean(reward_ce, batch.mask, rho)
    consistency = consistency / batch.action.shape[0]
    metrics = {"loss/consistency": consistency, "loss/reward": reward_loss}
    if penalty is not None:
        metrics["value/soft_penalty"] = masked_mean(penalty, batch.mask)
    value_total, value_metrics = _value_loss(model, params, zs, batch, td, key_drop, rho)
    metrics.update(value_metrics)
    total = consistency_coef * consistency + reward_coef * reward_loss + value_coef * value_total
    if model.termination:
        term_loss, term_metrics = _termination_terms(model, params, zs, batch)
        total = total + termination_coef * term_loss
        metrics.update(term_metrics)
    metrics["loss/world_model"] = total
    return total, (zs, metrics)


def _latent_rollout(model: WorldModel, params, batch: Batch, next_z, rho: float):
    """The latent rollout from the first observation through the batch's actions, and its
    consistency with the encoded next observations ``next_z`` float[H, B, L].

    Returns:
        (zs, consistency): zs float[H+1, B, L]; the rho-weighted masked MSE summed over the H
        steps (the caller divides by H).
    """
    z = model.encode(params, batch.obs[0])
    zs, consistency = [z], 0.0
    for t in range(batch.action.shape[0]):
        z = model.next(params, z, batch.action[t])
        consistency = consistency + rho**t * masked_mean(jnp.mean((z - next_z[t]) ** 2, axis=-1), batch.mask[t])
        zs.append(z)
    return jnp.stack(zs), consistency


def _value_loss(model: WorldModel, params, zs, batch: Batch, td, key_drop, rho: float):
    """The mean over Q ensembles of their value losses against ``td`` float[G, H, B], with
    each ensemble's loss, TD target and Q at the replay's actions as metrics."""
    c = model.cfg
    metrics = {}
    q_logits = model.q(params, zs[:-1], batch.action, reduce="logits", dropout_key=key_drop)  # [G, Q, H, B, bins]
    value_ce = gm.soft_ce(q_logits, td[:, None], c.num_bins, c.vmin, c.vmax)  # [G, Q, H, B]
    value_total = 0.0
    for g, role in enumerate(model.q_roles):
        value_loss = jnp.mean(jnp.stack([rho_mean(value_ce[g, q], batch.mask, rho) for q in range(c.num_q)]))
        value_total = value_total + value_loss / len(model.q_roles)
        suffix = "" if role == "s" else f"_{role}"
        metrics[f"loss/value{suffix}"] = value_loss
        metrics[f"value/td_target{suffix}"] = masked_mean(td[g], batch.mask)
        # Q at the replay's own actions, beside value/q (at pi_s's): a gap between the two is an
        # actor exploiting Q at the state in hand; no gap but a high Q is bias the bootstrap carries.
        q_data = jnp.mean(gm.two_hot_inv(q_logits[g], c.num_bins, c.vmin, c.vmax), axis=0)
        metrics[f"value/q_data{suffix}"] = masked_mean(q_data, batch.mask)
    return value_total, metrics


def _termination_terms(model: WorldModel, params, zs, batch: Batch):
    """The termination head's loss and its calibration metrics."""
    # Predicted from the rollout's own latents z_1..z_H (not detached), as TD-MPC2 does.
    term_logits = model.termination_logit(params, zs[1:])
    term_loss = termination_loss(term_logits, batch.terminated, batch.mask)
    # Calibration: the head's mean predicted probability beside the data's termination
    # rate on the same transitions (the planner and the TD targets trust the head).
    metrics = {"loss/termination": term_loss,
               "termination/predicted": masked_mean(jax.nn.sigmoid(term_logits), batch.mask),
               "termination/rate": masked_mean(batch.terminated.astype(jnp.float32), batch.mask)}
    return term_loss, metrics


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


def detach_qs(params):
    """``params`` with the Q ensembles detached: a policy's gradient reaches Q through the action only."""
    return {**params, "qs": jax.lax.stop_gradient(params["qs"])}


def pi_s_loss(model: WorldModel, params, zs, dist, prior, valid, scale, key, *, rho: float, tau: float,
              entropy_coef: float, kl_weight: float, entropy_tanh_jacobian: bool = False):
    """The planning policy pi_s on the (detached) rollout latents zs float[H+1, B, L].

    Maximizes ``(Q_s(z, a) - kl_weight * KL(pi_s || pi_reg)) / scale + entropy_coef * H~(pi_s)``
    with a ~ pi_s, ``H~`` TD-MPC2's scaled entropy (with the tanh Jacobian where
    ``entropy_tanh_jacobian``: HumanoidBench's TD-MPC2), the KL summed over the action's
    dimensions (``kl_weight``: :attr:`gem_mjx.variant.Variant.kl_weight`; pi_reg detached; only where a
    ``reg`` policy exists: PO-MPC, GEM-MPC, eq:pompc_policy_update) and Q the mean of 2 random
    heads with dropout, as TD-MPC2's policy update sees it. TD-MPC2: no prior, ``entropy_coef``
    1e-4; GEM-MPC: ``entropy_coef`` 0. ``scale`` is Q's running 5-95 percentile range, updated
    first on ``Q(z_0)``: it sets the step size of the Q and KL terms together, so it does not
    move their balance.

    Args:
        dist: pi_s's pre-squash (mean, log_std) at zs, float[H+1, B, A] each.
        prior: pi_reg's (mean, log_std) at zs, or None (no prior).

    Returns:
        (loss, (new scale, metrics)).
    """
    key_pi, key_q, key_drop = jax.random.split(key, 3)
    zs = jax.lax.stop_gradient(zs)
    mean, log_std = dist
    sample = model.sample(mean, log_std, key_pi)
    q = model.q(detach_qs(params), zs, sample.action, key_q, "avg", roles=("s",), dropout_key=key_drop)[0]  # [H+1, B]
    new_scale = update_scale(scale, q[0], tau)
    entropy = sample.scaled_entropy + (sample.squash_log_det if entropy_tanh_jacobian else 0.0)
    objective = q / new_scale + entropy_coef * entropy
    metrics = {"pi/scale": new_scale, "pi/log_std": jnp.mean(sample.log_std), "value/q": masked_mean(q, valid)}
    if entropy_coef > 0:
        metrics["pi/entropy"] = masked_mean(-sample.log_prob, valid)
        metrics["pi/scaled_entropy"] = masked_mean(entropy, valid)
    if prior is not None:
        prior_mean, prior_log_std = jax.lax.stop_gradient(prior)
        kl = gm.gaussian_kl(mean, log_std, prior_mean, prior_log_std)  # summed over the action
        objective = objective - kl_weight * kl / new_scale
        metrics["kl/pi_s_reg"] = masked_mean(kl / model.action_dim, valid)  # per dimension, as logged before
        metrics["pi_reg/log_std"] = jnp.mean(prior_log_std)
    loss = rho_mean(-objective, valid, rho)
    metrics["loss/pi"] = loss
    return loss, (new_scale, metrics)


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


def distillation_targets(model: WorldModel, batch: Batch):
    """The stored plans as pre-squash (mean, std) float[H, B, A] each, and which of them to
    distill float[H, B]: inside the episode and a real plan (seed-phase random actions have
    no planning distribution)."""
    c = model.cfg
    mean, log_std = plan_to_presquash(batch.plan_mean, batch.plan_std, c.log_std_min, c.log_std_max)
    return mean, jnp.exp(log_std), batch.mask * batch.planned


def pi_reg_loss(model: WorldModel, dist, batch: Batch, gate: gating.GateResult, *, rho: float):
    """pi_reg (eq:fkl_loss): KL(pi_P || pi_reg) to the stored plans of the H transitions, mean
    over the action, over the targets that are valid and pass eq:reg_gating (``gate``, from
    :func:`gating.passes`: raw Q_s, samples of pi_reg; passed bool[H, B]). ``dist``: pi_reg's
    (mean, log_std) float[H, B, A] at the latents the plans were made at. Returns (loss, metrics)."""
    mean, log_std = dist
    plan_mu, plan_sigma, targets = distillation_targets(model, batch)
    fkl = forward_kl_to_plan(plan_mu, plan_sigma, mean, log_std)  # [H, B]
    loss = rho_mean(fkl, gate.passed * targets, rho)
    return loss, {"loss/pi_reg": loss, "kl/reg_plan": masked_mean(fkl, targets),
                  **gating.count_metrics("reg", gate, targets)}


def pi_bc_loss(model: WorldModel, dist, batch: Batch, gate: gating.GateResult, kl_scale, key, *, rho: float, tau: float,
               divergence: str, entropy_coef: float, kl_scaled: bool):
    """pi_bc (eq:rkl_loss): KL(pi_bc || pi_P) (``divergence="forward"``: KL(pi_P || pi_bc)) to the
    stored plans, mean over the action, over the targets that are valid and pass eq:bc_gating
    (``gate``, from :func:`gating.passes`: raw Q_bc, samples of pi_bc). ``dist``:
    pi_bc's (mean, log_std) float[H, B, A] at the latents the plans were made at. BMPC:
    ``kl_scaled`` divides the KL by its own running 5-95 percentile range ``kl_scale``
    (updated on the first step's valid targets) and ``entropy_coef`` adds TD-MPC2's scaled
    entropy bonus.

    Returns:
        (loss, (new kl_scale, metrics)).
    """
    mean, log_std = dist
    plan_mu, plan_sigma, targets = distillation_targets(model, batch)
    kl = (reverse_kl_to_plan if divergence == "reverse" else forward_kl_to_plan)(plan_mu, plan_sigma, mean, log_std)
    per_step, metrics = kl, {}
    if kl_scaled:
        kl_scale = update_scale(kl_scale, kl[0], tau, valid=targets[0] > 0)
        per_step = per_step / kl_scale
        metrics["pi_bc/kl_scale"] = kl_scale
    if entropy_coef > 0:
        per_step = per_step - entropy_coef * model.sample(mean, log_std, key).scaled_entropy
    loss = rho_mean(per_step, gate.passed * targets, rho)
    metrics.update({"loss/pi_bc": loss, "kl/bc_plan": masked_mean(kl, targets), "pi_bc/log_std": jnp.mean(log_std),
                    **gating.count_metrics("bc", gate, targets)})
    return loss, (kl_scale, metrics)
