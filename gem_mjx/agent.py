"""The agent of every variant: initialization, one gradient update, planning-based acting.

One agent serves TD-MPC2, PO-MPC, BMPC and GEM-MPC; ``cfg.agent`` decides which policies
and Q ensembles exist (``model_for``), how they learn (``update``) and how many MPPI
branches plan (``act``). Everything is a pure function of an :class:`AgentState`; the
training loop vmaps these over seeds and calls them inside one jitted scan.

One optax ``multi_transform`` optimizer holds three Adam groups: ``encoder`` (lr x
``enc_lr_scale``), ``model`` (dynamics, reward, Q ensemble) and ``pi`` (eps
``policy_adam_eps``). Gradients are clipped to ``grad_clip_norm`` by global norm per part
(world model, policy), as TD-MPC2 clips its two optimizers. World model and policy losses
are differentiated together in one backward pass; their parameters do not overlap (the
policy loss sees detached latents and detached Q parameters), so the only difference from
TD-MPC2's two sequential steps is that the policy sees Q from before this update's model step.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

from gem_mjx import losses, planner
from gem_mjx.config import Config, is_tdmpc2, policy_roles
from gem_mjx.planner import BranchedLatentModel, DecentralizedPlanResult, LatentModel
from gem_mjx.replay import Batch
from gem_mjx.types import AgentState
from gem_mjx.world_model import Model

_GROUP = {"encoder": "encoder", "dynamics": "model", "reward_head": "model", "qs": "model", "pi_head": "pi",
          "pi_heads": "pi"}
_POLICY_PARTS = ("pi_head", "pi_heads")


def model_for(cfg: Config, obs_dim: int, action_dim: int) -> Model:
    """The networks of ``cfg``'s variant: its policy roles and one Q ensemble per planning policy."""
    return Model(cfg.model, obs_dim, action_dim, policy_roles(cfg), tuple(cfg.agent.sampling_policies))


def param_labels(params):
    return {name: jax.tree.map(lambda _: _GROUP[name], sub) for name, sub in params.items()}


def make_optimizer(cfg: Config) -> optax.GradientTransformation:
    o = cfg.optim
    return optax.multi_transform(
        {
            "encoder": optax.adam(o.lr * o.enc_lr_scale),
            "model": optax.adam(o.lr),
            "pi": optax.adam(o.lr, eps=o.policy_adam_eps),
        },
        param_labels,
    )


def clip_by_part(grads, max_norm: float):
    """Clip the world-model part and the policy part of ``grads`` each to ``max_norm``.

    Returns:
        (clipped grads, norm of the world-model part, norm of the policy part).
    """
    wm = {k: v for k, v in grads.items() if k not in _POLICY_PARTS}
    pi = {k: v for k, v in grads.items() if k in _POLICY_PARTS}

    def clip(tree):
        norm = optax.tree.norm(tree)
        factor = jnp.minimum(1.0, max_norm / (norm + 1e-6))
        return jax.tree.map(lambda g: g * factor, tree), norm

    wm, wm_norm = clip(wm)
    pi, pi_norm = clip(pi)
    return {**wm, **pi}, wm_norm, pi_norm


def init_agent(key, model: Model, cfg: Config) -> AgentState:
    params = model.init(key)
    return AgentState(
        params=params,
        target_qs=params["qs"],
        opt_state=make_optimizer(cfg).init(params),
        scale=jnp.ones((), jnp.float32),
        updates=jnp.zeros((), jnp.int32),
    )


def update(state: AgentState, batch: Batch, key, model: Model, cfg: Config, discount: float):
    """One gradient update of every network of the variant. Returns (new state, metrics)."""
    key_wm, key_pi = jax.random.split(key)

    def total_loss(params):
        wm_loss, (zs, wm_metrics) = losses.world_model_loss(
            model, params, state.target_qs, batch, key_wm, cfg, discount, state.scale
        )
        if is_tdmpc2(cfg):
            pi_loss, (new_scale, pi_metrics) = losses.policy_loss(
                model, params, zs, batch.mask, state.scale, key_pi, cfg
            )
        else:
            pi_loss, (new_scale, pi_metrics) = losses.sampling_policy_losses(
                model, params, zs, batch, state.scale, key_pi, cfg
            )
        return wm_loss + pi_loss, (new_scale, {**wm_metrics, **pi_metrics})

    grads, (new_scale, metrics) = jax.grad(total_loss, has_aux=True)(state.params)
    grads, wm_norm, pi_norm = clip_by_part(grads, cfg.optim.grad_clip_norm)
    updates, opt_state = make_optimizer(cfg).update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    tau = cfg.optim.tau
    target_qs = jax.tree.map(lambda t, p: (1.0 - tau) * t + tau * p, state.target_qs, params["qs"])
    metrics = {**metrics, "grad_norm/world_model": wm_norm, "grad_norm/pi": pi_norm}
    new_state = AgentState(params=params, target_qs=target_qs, opt_state=opt_state, scale=new_scale,
                           updates=state.updates + 1)
    return new_state, metrics


# ----------------------------------------------------------------------------- planning


def num_branches(cfg: Config) -> int:
    return len(cfg.agent.sampling_policies)


def latent_model(model: Model, params, role: str = "s") -> LatentModel:
    """One planning policy and its own Q at the horizon (eq:mppi_evaluation)."""

    def terminal_value(z, key):
        # Q at an action of the sampling policy, mean of 2 random heads.
        key_pi, key_q = jax.random.split(key)
        action = model.sample_policy(params, z, key_pi, role).action
        return model.q_value(params, z, action, key_q, "avg", role=role)

    return LatentModel(
        next=lambda z, a: model.next(params, z, a),
        reward=lambda z, a: model.reward(params, z, a),
        policy=lambda z, key: model.sample_policy(params, z, key, role).action,
        terminal_value=terminal_value,
    )


def branched_latent_model(model: Model, params) -> BranchedLatentModel:
    """pi_s (branch 0) and pi_bc (branch 1), scored with eq:alg_evaluation."""
    index = jnp.array([model.policy_index("s"), model.policy_index("bc")])

    def policy(z, key, branch):
        mean, log_std = model.policy_dist(params, z, index[branch])
        return model.sample_from(mean, log_std, key).action

    def terminal_value(z, key):
        # (Q_s(z_H, a ~ pi_s) + Q_bc(z_H, a ~ pi_bc)) / 2, each the mean of 2 random heads.
        key_s, key_bc, key_q = jax.random.split(key, 3)
        means, log_stds = model.policy_dists_of(params, z, (model.policy_index("s"), model.policy_index("bc")))
        a_s = model.sample_from(means[0], log_stds[0], key_s).action
        a_bc = model.sample_from(means[1], log_stds[1], key_bc).action
        q = model.q_pair(params, z, jnp.stack([a_s, a_bc]), key_q)  # [2 ensembles, 2 heads, B]
        return jnp.mean(q, axis=(0, 1))

    return BranchedLatentModel(
        next=lambda z, a: model.next(params, z, a),
        reward=lambda z, a: model.reward(params, z, a),
        policy=policy,
        terminal_value=terminal_value,
    )


def planning_model(model: Model, cfg: Config) -> Model:
    """The model the planner runs: the same parameters, matmuls in ``planner.plan_matmul_dtype``."""
    dtype = cfg.planner.plan_matmul_dtype
    if dtype is None or dtype == model.cfg.matmul_dtype:
        return model
    return dataclasses.replace(model, cfg=dataclasses.replace(model.cfg, matmul_dtype=dtype))


def plan_latents(state: AgentState, z, init_means, key, model: Model, cfg: Config, discount: float,
                 eval_mode: bool = False) -> DecentralizedPlanResult:
    """Plan from latents z float[N, L], each branch from init_means float[N, branches, H, A]."""
    model = planning_model(model, cfg)
    keys = jax.random.split(key, z.shape[0])
    if num_branches(cfg) == 1:
        lm = latent_model(model, state.params, cfg.agent.sampling_policies[0])
        result = jax.vmap(
            lambda z0, mean0, k: planner.plan(lm, z0, mean0, k, cfg.planner, model.action_dim, discount, eval_mode)
        )(z, init_means[:, 0], keys)
        return DecentralizedPlanResult(
            action=result.action, mean=result.mean, std=result.std, value=result.value,
            selected=jnp.zeros(z.shape[0], jnp.int32), branch_values=result.value[:, None],
            branch_means=result.mean[:, None],
        )
    blm = branched_latent_model(model, state.params)
    a = cfg.agent
    return jax.vmap(
        lambda z0, means0, k: planner.plan_decentralized(
            blm, z0, means0, k, cfg.planner, model.action_dim, discount, a.branch_pi_trajs, a.branch_elites, eval_mode
        )
    )(z, init_means, keys)


def act(state: AgentState, obs, prev_means, is_first, key, model: Model, cfg: Config, discount: float,
        eval_mode: bool = False) -> DecentralizedPlanResult:
    """Plan for a batch of envs: obs float[N, obs], prev_means float[N, branches, H, A] (each
    branch's last final mean, its warm start), is_first bool[N]."""
    z = model.encode(state.params, obs)
    init_means = jax.vmap(jax.vmap(planner.warm_start, in_axes=(0, None)))(prev_means, is_first)
    return plan_latents(state, z, init_means, key, model, cfg, discount, eval_mode)
