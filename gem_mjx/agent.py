"""The agent of every variant: initialization, one gradient update, planning-based acting.

One agent serves TD-MPC2, PO-MPC, BMPC and GEM-MPC; ``cfg.agent`` decides which policies
and Q ensembles exist (``model_for``), how they learn (``update``) and how many MPPI
branches plan (``act``). Everything is a pure function of an :class:`AgentState`; the
training loop vmaps these over seeds and calls them inside one jitted scan.

One optax ``multi_transform`` optimizer holds three Adam groups: ``encoder`` (lr x
``enc_lr_scale``), ``model`` (dynamics, reward, termination, Q ensembles) and ``pi`` (eps
``policy_adam_eps``). Gradients are clipped to ``grad_clip_norm`` by global norm per part: the
world model, and each policy on its own (pi_s, pi_reg and pi_bc have different losses, so one
policy's large distillation gradient must not shrink another's step). World model and policy
losses are differentiated together in one backward pass; their parameters do not overlap (the
policy loss sees detached latents and detached Q parameters), so the only difference from
TD-MPC2's two sequential steps is that the policy sees Q from before this update's model step.
Pretraining updates (``train_policies`` false) leave the policies, their optimizer state and
the running scales as they are.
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

_GROUP = {"encoder": "encoder", "dynamics": "model", "reward_head": "model", "termination_head": "model",
          "qs": "model", "pi_head": "pi", "pi_heads": "pi"}
_POLICY_PARTS = ("pi_head", "pi_heads")


def model_for(cfg: Config, obs_dim: int, action_dim: int, can_terminate: bool = False) -> Model:
    """The networks of ``cfg``'s variant: its policy roles, one Q ensemble per planning policy,
    and a termination head where ``model.termination`` (default: the task ``can_terminate``)."""
    termination = can_terminate if cfg.model.termination is None else cfg.model.termination
    return Model(cfg.model, obs_dim, action_dim, policy_roles(cfg), tuple(cfg.agent.sampling_policies), termination)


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


def _clip_factor(norm, max_norm: float):
    return jnp.minimum(1.0, max_norm / (norm + 1e-6))


def clip_by_part(grads, max_norm: float):
    """Clip the world-model part of ``grads`` and each policy's part on its own to ``max_norm``
    (global norm within each part).

    The policies of a variant are either one ``pi_head`` or the stacked ``pi_heads`` (row p
    of every leaf is policy p).

    Returns:
        (clipped grads, norm of the world-model part, float[P] norm of each policy's part).
    """
    wm = {k: v for k, v in grads.items() if k not in _POLICY_PARTS}
    wm_norm = optax.tree.norm(wm)
    wm = jax.tree.map(lambda g: g * _clip_factor(wm_norm, max_norm), wm)
    if "pi_heads" in grads:
        leaves = jax.tree.leaves(grads["pi_heads"])
        pi_norms = jnp.sqrt(sum(jnp.sum(g.reshape(g.shape[0], -1) ** 2, axis=1) for g in leaves))  # [P]
        factor = _clip_factor(pi_norms, max_norm)
        pi = {"pi_heads": jax.tree.map(lambda g: g * factor.reshape((-1,) + (1,) * (g.ndim - 1)), grads["pi_heads"])}
    else:
        pi_norms = optax.tree.norm(grads["pi_head"])[None]
        pi = {"pi_head": jax.tree.map(lambda g: g * _clip_factor(pi_norms[0], max_norm), grads["pi_head"])}
    return {**wm, **pi}, wm_norm, pi_norms


def init_agent(key, model: Model, cfg: Config) -> AgentState:
    params = model.init(key)
    return AgentState(
        params=params,
        target_qs=params["qs"],
        opt_state=make_optimizer(cfg).init(params),
        scale=jnp.ones((), jnp.float32),
        kl_scale=jnp.ones((), jnp.float32),
        updates=jnp.zeros((), jnp.int32),
    )


def update(state: AgentState, batch: Batch, key, model: Model, cfg: Config, discount: float,
           train_policies=True):
    """One gradient update of every network of the variant. Returns (new state, metrics).

    ``train_policies`` (a bool, traced or not): false in pretraining, where only the world
    model and the Q functions learn; the policies, their optimizer state and the running
    scales then stay as they are (the policy losses are still computed, for their metrics).
    """
    key_wm, key_pi = jax.random.split(key)
    scales = {"scale": state.scale, "kl_scale": state.kl_scale}

    def total_loss(params):
        wm_loss, (zs, wm_metrics) = losses.world_model_loss(model, params, state.target_qs, batch, key_wm, cfg,
                                                            discount)
        if is_tdmpc2(cfg):
            pi_loss, (new_scales, pi_metrics) = losses.policy_loss(
                model, params, zs, batch.mask, state.scale, key_pi, cfg
            )
        else:
            pi_loss, (new_scales, pi_metrics) = losses.sampling_policy_losses(
                model, params, zs, batch, scales, key_pi, cfg
            )
        return wm_loss + pi_loss, ({**scales, **new_scales}, {**wm_metrics, **pi_metrics})

    grads, (new_scales, metrics) = jax.grad(total_loss, has_aux=True)(state.params)
    grads, wm_norm, pi_norms = clip_by_part(grads, cfg.optim.grad_clip_norm)
    updates, opt_state = make_optimizer(cfg).update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    if train_policies is not True:
        keep = lambda new, old: jax.tree.map(lambda n, o: jnp.where(train_policies, n, o), new, old)  # noqa: E731
        params = {k: keep(v, state.params[k]) if k in _POLICY_PARTS else v for k, v in params.items()}
        inner = dict(opt_state.inner_states)
        inner["pi"] = keep(inner["pi"], state.opt_state.inner_states["pi"])
        opt_state = opt_state._replace(inner_states=inner)
        new_scales = keep(new_scales, scales)
    tau = cfg.optim.tau
    target_qs = jax.tree.map(lambda t, p: (1.0 - tau) * t + tau * p, state.target_qs, params["qs"])
    metrics = {**metrics, "grad_norm/world_model": wm_norm}
    for role, norm in zip(model.policy_roles, pi_norms):
        metrics[f"grad_norm/pi_{role}"] = norm
    new_state = AgentState(params=params, target_qs=target_qs, opt_state=opt_state, scale=new_scales["scale"],
                           kl_scale=new_scales["kl_scale"], updates=state.updates + 1)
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
        terminated=_terminated(model, params),
    )


def _terminated(model: Model, params):
    """The planner's termination model: 1.0 where the head predicts termination, or None."""
    return (lambda z: model.terminated(params, z)) if model.termination else None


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
        terminated=_terminated(model, params),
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
            action=result.action, mean=result.mean, std=result.std, value=result.value, elite=result.elite,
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


def plan_target_mean(plan: DecentralizedPlanResult, cfg: Config):
    """The first-action mean stored as the planning target: float[..., A]. ``"mean"``: the
    selected branch's MPPI mean (the paper's a_P); ``"elite"``: its chosen elite (BMPC)."""
    return plan.elite if cfg.agent.plan_target == "elite" else plan.mean[..., 0, :]
