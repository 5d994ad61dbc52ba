"""State containers of the agent and the training loop, and the axis conventions.

Axis order, outermost first: ``[seed, env, ...]`` for per-env state, ``[seed, env, row]`` in
the replay buffer, and time-major ``[T, B, ...]`` for sampled sub-trajectories (``T = H+1``
observations, ``H`` transitions). Code below the seed ``vmap`` never sees the seed axis.
Other containers: ``envs.base.State`` (environments), ``gem_mjx.replay.ReplayState`` and
``Batch`` (replay), ``gem_mjx.planner.PlanResult`` (planning).
"""

from __future__ import annotations

from typing import Any

import jax
from flax import struct

from envs.base import State as EnvState
from gem_mjx.replay import ReplayState


@struct.dataclass
class AgentState:
    """Everything that learning updates, for one seed."""

    params: dict[str, Any]  # gem_mjx.world_model.WorldModelNetwork parameters: world model, policies, Q ensembles
    target_qs: dict[str, Any]  # polyak average of params["qs"]
    opt_state: Any  # one optax multi_transform state
    scale: jax.Array  # float32[] running 5-95 percentile range of Q (>= 1)
    kl_scale: jax.Array  # float32[] running 5-95 percentile range of pi_bc's KL to the plans (BMPC; else 1)
    updates: jax.Array  # int32[] gradient updates done


@struct.dataclass
class SeedHealth:
    """Whether a seed diverged. A seed whose update metrics, parameters or optimizer state go
    non-finite is frozen at its last finite state for the rest of the run."""

    frozen: jax.Array  # bool[]
    step: jax.Array  # int32[] agent step at which it froze (-1 while healthy)
    cause: jax.Array  # int32[] index into Trainer.health_causes of the first non-finite value (-1)


@struct.dataclass
class SeedCarry:
    """One seed's share of the training carry (vmapped over seeds)."""

    agent: AgentState
    replay: ReplayState
    env_state: EnvState  # batched over num_envs
    plan_mean: jax.Array  # float32[N, branches, H, A] each MPPI branch's last final mean (warm start)
    key: jax.Array  # PRNG key of this seed
    eval_key: jax.Array  # PRNG key of this seed's evaluations (folded with the evaluation index)
    health: SeedHealth


@struct.dataclass
class TrainCarry:
    """The whole carry of the jitted training chunk."""

    seeds: SeedCarry  # leaves [S, ...]
    step: jax.Array  # int32[] agent steps per seed done so far (shared by all seeds)
    updates: jax.Array  # int32[] gradient updates per seed done so far (shared by all seeds)
