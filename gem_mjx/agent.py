"""TD-MPC2 agent: initialization, one gradient update, and planning-based acting.

Everything is a pure function of an :class:`AgentState`; the training loop vmaps these over
seeds and calls them inside one jitted scan.

One optax ``multi_transform`` optimizer holds three Adam groups: ``encoder`` (lr x
``enc_lr_scale``), ``model`` (dynamics, reward, Q ensemble) and ``pi`` (eps
``policy_adam_eps``). Gradients are clipped to ``grad_clip_norm`` by global norm per part
(world model, policy), as TD-MPC2 clips its two optimizers. World model and policy losses
are differentiated together in one backward pass; their parameters do not overlap (the
policy loss sees detached latents and detached Q parameters), so the only difference from
TD-MPC2's two sequential steps is that the policy sees Q from before this update's model step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from gem_mjx import losses, planner
from gem_mjx.config import Config
from gem_mjx.planner import LatentModel, PlanResult
from gem_mjx.replay import Batch
from gem_mjx.types import AgentState
from gem_mjx.world_model import Model

_GROUP = {"encoder": "encoder", "dynamics": "model", "reward_head": "model", "qs": "model", "pi_head": "pi"}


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
    wm = {k: v for k, v in grads.items() if k != "pi_head"}
    pi = {"pi_head": grads["pi_head"]}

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
    """One TD-MPC2 gradient update. Returns (new state, metrics)."""
    key_wm, key_pi = jax.random.split(key)

    def total_loss(params):
        wm_loss, (zs, wm_metrics) = losses.world_model_loss(
            model, params, state.target_qs, batch, key_wm, cfg, discount
        )
        pi_loss, (new_scale, pi_metrics) = losses.policy_loss(
            model, params, zs, batch.mask, state.scale, key_pi, cfg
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


def latent_model(model: Model, params) -> LatentModel:
    def terminal_value(z, key):
        # eq:mppi_evaluation: Q at an action of the sampling policy, mean of 2 random heads.
        key_pi, key_q = jax.random.split(key)
        return model.q_value(params, z, model.sample_policy(params, z, key_pi).action, key_q, "avg")

    return LatentModel(
        next=lambda z, a: model.next(params, z, a),
        reward=lambda z, a: model.reward(params, z, a),
        policy=lambda z, key: model.sample_policy(params, z, key).action,
        terminal_value=terminal_value,
    )


def act(state: AgentState, obs, prev_mean, is_first, key, model: Model, cfg: Config, discount: float,
        eval_mode: bool = False) -> PlanResult:
    """Plan for a batch of envs: obs float[N, obs], prev_mean float[N, H, A], is_first bool[N]."""
    z = model.encode(state.params, obs)
    init_mean = jax.vmap(planner.warm_start)(prev_mean, is_first)
    lm = latent_model(model, state.params)
    keys = jax.random.split(key, obs.shape[0])
    return jax.vmap(
        lambda z0, mean0, k: planner.plan(lm, z0, mean0, k, cfg.planner, model.action_dim, discount, eval_mode)
    )(z, init_mean, keys)
