"""The step schedule of a training job: how many scan steps a chunk has, when the seed phase
ends, how many gradient updates each step runs, and how many replay rows each env keeps.

One pure function of the config and the task (:func:`make_schedule`), so that the train loop,
the benchmarks and the memory estimate count alike.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from gem_mjx import math as gm
from gem_mjx import replay as replay_lib
from gem_mjx.config import Config

# Random-action steps before learning on HumanoidBench (the paper: "random walks for 1e4
# total environment steps"); DMC keeps TD-MPC2's max(1000, 5 * episode length).
HUMANOIDBENCH_SEED_STEPS = 10_000


def default_seed_steps(env) -> int:
    """The seed phase of ``env``'s suite when ``train.seed_steps`` is none."""
    if env.suite == "humanoidbench":
        return HUMANOIDBENCH_SEED_STEPS
    return gm.seed_steps(env.episode_length)


@dataclasses.dataclass(frozen=True)
class Schedule:
    num_envs: int
    seed_steps: int  # agent steps of random actions before learning (shared by all seeds)
    updates_per_step: int  # gradient updates per scan step after the seed phase: num_envs * utd
    pretrain_updates: int  # updates at the step that crosses seed_steps: seed_steps * utd
    scan_steps: int  # scan steps per chunk
    replay_rows: int  # replay rows per env

    @property
    def steps_per_chunk(self) -> int:
        """Agent steps per seed per chunk."""
        return self.scan_steps * self.num_envs

    def updates_at(self, step):
        """Updates of the scan step that starts at agent step ``step`` (int or traced int32):
        none in the seed phase, the pretraining updates at the step that crosses it, then
        ``updates_per_step``."""
        after = step + self.num_envs
        return jnp.where(after < self.seed_steps, 0,
                         jnp.where(step < self.seed_steps, self.pretrain_updates, self.updates_per_step))


def make_schedule(cfg: Config, env) -> Schedule:
    num_envs = cfg.env.num_envs
    seed_steps = cfg.train.seed_steps if cfg.train.seed_steps is not None else default_seed_steps(env)
    return Schedule(
        num_envs=num_envs,
        seed_steps=seed_steps,
        updates_per_step=int(round(num_envs * cfg.train.utd)),
        pretrain_updates=int(round(seed_steps * cfg.train.utd)),
        scan_steps=max(1, cfg.logging.log_every // num_envs),
        replay_rows=replay_lib.rows_per_env(cfg.replay.capacity, num_envs),
    )
