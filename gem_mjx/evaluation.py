"""Evaluation episodes: one unroll that serves the training loop's evaluation and the recordings.

:func:`unroll` plays ``episodes`` episodes of one seed's agent on device, planning in eval
mode (no exploration noise), each from its own random reset and without auto-reset: an env
whose episode ended keeps its last state, and its later steps are masked (``alive``). A step
whose physics went non-finite ends its episode with reward 0, so that a blow-up cannot turn
an evaluation return into NaN.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from gem_mjx import acting
from gem_mjx.config import Config
from gem_mjx.types import AgentState
from gem_mjx.world_model import WorldModel


def unroll(env, agent_state: AgentState, key, episodes: int, model: WorldModel, cfg: Config, discount: float,
           observe: Callable | None = None):
    """Play ``episodes`` evaluation episodes of ``env.episode_length`` steps (``env`` unbatched).

    Args:
        observe: optional ``f(state, stepped, plan) -> dict`` of extra per-step outputs, with
            ``state`` the env state after the step (a finished env's last one), ``stepped``
            the raw step's state and ``plan`` the planner's result.

    Returns:
        (reset state batched over episodes, per-step outputs with leaves [T, episodes, ...]:
        ``alive`` bool (the episode was running when the step was taken), ``reward`` (0 where
        not alive), and whatever ``observe`` adds).
    """
    horizon, action_dim = cfg.planner.horizon, env.action_size
    reset, step = jax.vmap(env.reset), jax.vmap(env.step)
    key_reset, key_run = jax.random.split(key)
    first = reset(jax.random.split(key_reset, episodes))

    def body(carry, inputs):
        state, prev_means, alive = carry
        key, t = inputs
        plan = acting.act(agent_state, state.obs, prev_means, jnp.full((episodes,), t == 0), key, model, cfg,
                             discount, eval_mode=True)
        stepped = step(state, plan.action)
        finite = jnp.isfinite(stepped.reward) & jnp.all(jnp.isfinite(stepped.obs), axis=-1)
        moves = alive & finite
        state = jax.tree.map(lambda n, o: jnp.where(moves.reshape((-1,) + (1,) * (n.ndim - 1)), n, o), stepped, state)
        out = {"alive": alive, "reward": jnp.where(moves, stepped.reward, 0.0)}
        if observe is not None:
            out.update(observe(state, stepped, plan))
        return (state, plan.branch_means, moves & ~stepped.done), out

    init = (first, jnp.zeros((episodes, acting.num_branches(cfg), horizon, action_dim)),
            jnp.ones((episodes,), bool))
    length = env.episode_length
    _, outs = jax.lax.scan(body, init, (jax.random.split(key_run, length), jnp.arange(length)))
    return first, outs


def mean_return(env, agent_state: AgentState, key, episodes: int, model: WorldModel, cfg: Config,
                discount: float):
    """float[]: the mean return of ``episodes`` evaluation episodes."""
    _, outs = unroll(env, agent_state, key, episodes, model, cfg, discount)
    return jnp.mean(jnp.sum(outs["reward"], axis=0))
