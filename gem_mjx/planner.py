"""MPPI in latent space with policy-guided trajectories (TD-MPC2's planner).

One call plans for one environment; callers ``jax.vmap`` over envs (and seeds). The model is
given as plain functions (:class:`LatentModel`) so that the same planner serves the learned
world model and the toy models of the tests.

Per iteration: sample ``num_samples - num_pi_trajs`` action sequences around (mean, std),
clip to [-1, 1], add the ``num_pi_trajs`` policy rollouts (drawn once per plan), score all
with the H-step value, keep the ``num_elites`` best, and refit (mean, std) with weights
``exp(temperature * (value - max))`` (std clipped to [min_std, max_std]). The executed action
is an elite drawn with probability proportional to its weight, plus ``std[0]`` Gaussian noise
unless ``eval_mode``; the final mean warm-starts the next plan shifted by one step.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from gem_mjx import math as gm
from gem_mjx.config import PlannerConfig


@dataclasses.dataclass(frozen=True)
class LatentModel:
    """The model as functions of batched latents ``z`` float[B, L] and actions float[B, A]."""

    next: Callable  # (z, a) -> z
    reward: Callable  # (z, a) -> float[B]
    policy: Callable  # (z, key) -> a
    terminal_value: Callable  # (z, key) -> float[B], the bootstrap at the horizon (draws its own actions)
    # (z) -> float[B], 1.0 where reaching z terminates the episode; None: nothing terminates.
    terminated: Callable | None = None


@struct.dataclass
class PlanResult:
    """What a plan returns; ``mean``/``std`` are float[H, A], the rest per env."""

    action: jax.Array  # float[A] action to execute, in [-1, 1]
    mean: jax.Array  # float[H, A] final MPPI mean (warm start for the next plan)
    std: jax.Array  # float[H, A] final MPPI std
    value: jax.Array  # float[] H-step value estimate of the selected elite
    elite: jax.Array  # float[A] the selected elite's first action, before the exploration noise


def num_iterations(cfg: PlannerConfig, action_dim: int) -> int:
    """TD-MPC2 adds iterations for large action spaces (``action_dim >= 20``)."""
    return cfg.iterations + (cfg.extra_iterations_large_action if action_dim >= 20 else 0)


def warm_start(prev_mean, is_first):
    """Shift the previous plan's mean by one step (zeros at the end); zeros at episode start."""
    shifted = jnp.concatenate([prev_mean[1:], jnp.zeros_like(prev_mean[:1])], axis=0)
    return jnp.where(is_first, jnp.zeros_like(prev_mean), shifted)


def estimate_value(model: LatentModel, z, actions, discount: float, key):
    """sum_t discount^t r(z_t, a_t) + discount^H V(z_H), for actions float[H, B, A] -> float[B].

    With a termination model (TD-MPC2's episodic planning), rewards and the bootstrap stop
    after the first latent predicted to terminate: the reward of the step that reaches it
    still counts, nothing after it does.
    """
    horizon = actions.shape[0]
    ret = jnp.zeros(z.shape[0])
    weight = 1.0
    alive = jnp.ones(z.shape[0])
    for t in range(horizon):  # H is small and static: unrolled
        ret = ret + weight * alive * model.reward(z, actions[t])
        z = model.next(z, actions[t])
        weight = weight * discount
        if model.terminated is not None:
            alive = alive * (1.0 - model.terminated(z))
    return ret + weight * alive * model.terminal_value(z, key)


def policy_rollout(model: LatentModel, z, horizon: int, key):
    """Actions float[H, B, A] of the policy rolled through the latent dynamics from z[B, L]."""
    actions = []
    for t, step_key in enumerate(jax.random.split(key, horizon)):
        action = model.policy(z, step_key)
        actions.append(action)
        if t < horizon - 1:
            z = model.next(z, action)
    return jnp.stack(actions)


def mppi_refit(actions, value, cfg: PlannerConfig):
    """One MPPI update (eq:mppi_update) restricted to the ``num_elites`` best candidates.

    Weights ``w_i ~ exp(temperature * (Q_i - max Q))`` (TD-MPC2's temperature multiplies
    values: lambda = 1 / temperature); the new mean is the weighted mean of the elite action
    sequences, i.e. ``mean + sum_i w_i eps_i`` with ``eps_i`` the elites' deviations; the new
    std is the weighted RMS deviation from the new mean, clipped to [min_std, max_std].

    Args:
        actions: float[H, S, A] candidate sequences; value: float[S] their H-step values.

    Returns:
        (mean float[H, A], std float[H, A], elite actions float[H, K, A], elite values
        float[K], normalized weights float[K]).
    """
    elite_value, elite_index = jax.lax.top_k(value, cfg.num_elites)
    elite_actions = actions[:, elite_index]
    score = jnp.exp(cfg.temperature * (elite_value - jnp.max(elite_value)))
    score = score / jnp.sum(score)
    total = jnp.sum(score) + 1e-9
    mean = jnp.sum(score[None, :, None] * elite_actions, axis=1) / total
    var = jnp.sum(score[None, :, None] * (elite_actions - mean[:, None]) ** 2, axis=1) / total
    std = jnp.clip(jnp.sqrt(var), cfg.min_std, cfg.max_std)
    return mean, std, elite_actions, elite_value, score


def plan(
    model: LatentModel,
    z0,
    init_mean,
    key,
    cfg: PlannerConfig,
    action_dim: int,
    discount: float,
    eval_mode: bool = False,
    num_pi_trajs: int | None = None,
    iterations: int | None = None,
) -> PlanResult:
    """MPPI from one latent state ``z0`` float[L], starting at ``init_mean`` float[H, A]."""
    horizon, num_samples = cfg.horizon, cfg.num_samples
    num_pi = cfg.num_pi_trajs if num_pi_trajs is None else num_pi_trajs
    iterations = num_iterations(cfg, action_dim) if iterations is None else iterations
    if not 0 <= num_pi < num_samples or cfg.num_elites > num_samples:
        raise ValueError(f"planner needs 0 <= num_pi_trajs < num_samples and num_elites <= num_samples, got"
                         f" {num_pi}, {num_samples}, {cfg.num_elites}")
    key_pi, key_iter, key_select, key_noise = jax.random.split(key, 4)
    if num_pi > 0:
        pi_actions = policy_rollout(model, jnp.broadcast_to(z0, (num_pi,) + z0.shape), horizon, key_pi)
    else:
        pi_actions = jnp.zeros((horizon, 0, action_dim))
    z = jnp.broadcast_to(z0, (num_samples,) + z0.shape)

    def iteration(carry, key):
        mean, std, _, _, _ = carry
        key_sample, key_value = jax.random.split(key)
        noise = jax.random.normal(key_sample, (horizon, num_samples - num_pi, action_dim))
        sampled = jnp.clip(mean[:, None] + std[:, None] * noise, -1.0, 1.0)
        actions = jnp.concatenate([pi_actions, sampled], axis=1)
        value = jnp.nan_to_num(estimate_value(model, z, actions, discount, key_value), nan=0.0)
        return mppi_refit(actions, value, cfg), None

    init = (
        init_mean,
        jnp.full((horizon, action_dim), cfg.max_std),
        jnp.zeros((horizon, cfg.num_elites, action_dim)),
        jnp.zeros(cfg.num_elites),
        jnp.full(cfg.num_elites, 1.0 / cfg.num_elites),
    )
    (mean, std, elite_actions, elite_value, score), _ = jax.lax.scan(
        iteration, init, jax.random.split(key_iter, iterations), unroll=iterations if cfg.unroll_iterations else 1
    )
    chosen = gm.gumbel_argmax(key_select, jnp.log(score))
    elite = elite_actions[0, chosen]
    action = elite
    if not eval_mode:
        action = action + std[0] * jax.random.normal(key_noise, action.shape)
    return PlanResult(action=jnp.clip(action, -1.0, 1.0), mean=mean, std=std, value=elite_value[chosen], elite=elite)


# ----------------------------------------------------------------------------- GEM-MPC


@dataclasses.dataclass(frozen=True)
class BranchedLatentModel:
    """A latent model whose sampling policy depends on the branch (0: pi_s, 1: pi_bc).

    ``policy(z, key, branch)`` takes ``branch`` as an int32 scalar so that both branches run
    as one ``vmap`` (each branch gathers its own policy parameters).
    """

    next: Callable  # (z, a) -> z
    reward: Callable  # (z, a) -> float[B]
    policy: Callable  # (z, key, branch) -> a
    terminal_value: Callable  # (z, key) -> float[B]: eq:alg_evaluation's bootstrap
    terminated: Callable | None = None  # (z) -> float[B], as LatentModel.terminated


@struct.dataclass
class DecentralizedPlanResult:
    """The selected branch's plan and what both branches found."""

    action: jax.Array  # float[A] executed action (from the selected branch)
    mean: jax.Array  # float[H, A] selected branch's final mean (stored: first action)
    std: jax.Array  # float[H, A] selected branch's final std
    elite: jax.Array  # float[A] selected branch's chosen elite's first action, before noise
    value: jax.Array  # float[] eq:alg_evaluation value of the selected final mean
    selected: jax.Array  # int32[] 0: pi_s branch, 1: pi_bc branch
    branch_values: jax.Array  # float[2] eq:alg_evaluation value of each branch's final mean
    branch_means: jax.Array  # float[2, H, A] each branch's final mean (its next warm start)


def plan_decentralized(
    model: BranchedLatentModel,
    z0,
    init_means,
    key,
    cfg: PlannerConfig,
    action_dim: int,
    discount: float,
    n_bias: int,
    elites_per_branch: int,
    eval_mode: bool = False,
    iterations: int | None = None,
) -> DecentralizedPlanResult:
    """Decentralized MPPI: two independent branches, one batched computation.

    Each branch gets ``num_samples // 2`` candidates, ``n_bias`` of them from its own policy,
    keeps ``elites_per_branch`` elites and refits its own (mean, std) from its own warm start
    ``init_means[branch]``. Both final means are then scored with ``estimate_value`` (the
    model's ``terminal_value`` is eq:alg_evaluation's bootstrap) and the better one acts.
    """
    branch_cfg = dataclasses.replace(cfg, num_samples=cfg.num_samples // 2, num_elites=elites_per_branch,
                                     num_pi_trajs=n_bias)
    key_branches, key_score = jax.random.split(key)

    def branch_plan(branch, init_mean, key):
        lm = LatentModel(
            next=model.next,
            reward=model.reward,
            policy=lambda z, k: model.policy(z, k, branch),
            terminal_value=model.terminal_value,
            terminated=model.terminated,
        )
        return plan(lm, z0, init_mean, key, branch_cfg, action_dim, discount, eval_mode, iterations=iterations)

    results = jax.vmap(branch_plan)(jnp.arange(2, dtype=jnp.int32), init_means, jax.random.split(key_branches, 2))
    # Score both final mean sequences, [H, 2, A], from the same z0 with the same key.
    z = jnp.broadcast_to(z0, (2,) + z0.shape)
    scoring = LatentModel(next=model.next, reward=model.reward, policy=None, terminal_value=model.terminal_value,
                          terminated=model.terminated)
    branch_values = estimate_value(scoring, z, jnp.swapaxes(results.mean, 0, 1), discount, key_score)
    selected = jnp.argmax(branch_values).astype(jnp.int32)
    pick = lambda x: x[selected]  # noqa: E731
    return DecentralizedPlanResult(
        action=pick(results.action),
        mean=pick(results.mean),
        std=pick(results.std),
        elite=pick(results.elite),
        value=pick(branch_values),
        selected=selected,
        branch_values=branch_values,
        branch_means=results.mean,
    )
