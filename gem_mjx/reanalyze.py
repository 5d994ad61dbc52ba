"""Lazy reanalyze (BMPC; used by ``pompc_lr`` and ``bmpc``), on device inside the update.

Every ``agent.reanalyze_interval`` updates, the first ``agent.reanalyze_batch``
sub-trajectories of the sampled batch are re-planned with the current networks at each of
their H states (from a cold start, as BMPC does), and the new first-action (mean, std)
replaces the stored planning target, both in the replay buffer (so later samples see it)
and in the batch of this update. States whose transition leaves the episode (``mask == 0``)
keep their stored target. A re-planned row counts as planned from then on, seed-phase rows
included. Never during pretraining (the train loop's ``pretraining`` flag): the networks that
would re-plan have not learned yet. BMPC's policies propose wider trajectories here
(:func:`exploring_model`).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from gem_mjx import acting
from gem_mjx.config import Config
from gem_mjx.replay import Batch, ReplayState
from gem_mjx.types import AgentState
from gem_mjx.world_model import WorldModel


def reanalyze(state: AgentState, replay: ReplayState, batch: Batch, key, model: WorldModel, cfg: Config,
              discount: float) -> tuple[ReplayState, Batch]:
    """Re-plan ``cfg.agent.reanalyze_batch`` sub-trajectories; returns (replay, batch) updated."""
    k = cfg.agent.reanalyze_batch
    horizon, action_dim = batch.action.shape[0], batch.action.shape[-1]
    obs = batch.obs[:horizon, :k]  # [H, k, obs]: the states the stored plans were made at
    z = model.encode(state.params, obs.reshape((horizon * k,) + obs.shape[2:]))
    cold = jnp.zeros((horizon * k, acting.num_branches(cfg), horizon, action_dim))
    plan = acting.plan_latents(state, z, cold, key, exploring_model(model, cfg), cfg, discount)
    new_mean = acting.plan_target_mean(plan, cfg).reshape(horizon, k, action_dim)
    new_std = plan.std[:, 0].reshape(horizon, k, action_dim)

    valid = batch.mask[:, :k] > 0  # [H, k]
    # Transition t of a sub-trajectory is stored in the row after its obs[t]; states that leave
    # the episode are pointed past the buffer and dropped, so they never overwrite a row that
    # another sub-trajectory of the slice re-planned.
    rows = (batch.start[None, :k] + jnp.arange(horizon)[:, None] + 1) % replay.rows  # [H, k]
    rows = jnp.where(valid, rows, replay.rows)
    envs = jnp.broadcast_to(batch.env[None, :k], rows.shape)
    replay = replay.replace(plan_mean=replay.plan_mean.at[envs, rows].set(new_mean, mode="drop"),
                            plan_std=replay.plan_std.at[envs, rows].set(new_std, mode="drop"),
                            planned=replay.planned.at[envs, rows].set(True, mode="drop"))
    keep = lambda new, old: jnp.where(valid[..., None], new, old)  # noqa: E731
    batch = batch.replace(plan_mean=batch.plan_mean.at[:, :k].set(keep(new_mean, batch.plan_mean[:, :k])),
                          plan_std=batch.plan_std.at[:, :k].set(keep(new_std, batch.plan_std[:, :k])),
                          planned=batch.planned.at[:, :k].set(valid | batch.planned[:, :k]))
    return replay, batch


def exploring_model(model: WorldModel, cfg: Config) -> WorldModel:
    """The model whose policies plan in reanalyze: their log std mapped into
    ``agent.reanalyze_log_std_min/max`` where set (BMPC), else the model itself. The
    reanalyze range replaces pi_s's own floor too (``model.pi_s_log_std_min``)."""
    a = cfg.agent
    if a.reanalyze_log_std_min is None and a.reanalyze_log_std_max is None:
        return model
    low = model.cfg.log_std_min if a.reanalyze_log_std_min is None else a.reanalyze_log_std_min
    high = model.cfg.log_std_max if a.reanalyze_log_std_max is None else a.reanalyze_log_std_max
    return dataclasses.replace(model, cfg=dataclasses.replace(model.cfg, log_std_min=low, log_std_max=high,
                                                                  pi_s_log_std_min=None))
