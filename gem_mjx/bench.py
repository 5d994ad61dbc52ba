"""Steady-state throughput measurements (``gem-mjx bench ...``).

Every figure is taken after compilation and one warm-up call, with ``block_until_ready``,
over a jitted ``lax.scan`` of ``steps`` agent steps (random actions, auto-reset on).
"""

from __future__ import annotations

import dataclasses
import statistics
import time
import typing
from typing import Any

import jax
import jax.numpy as jnp

import envs
from gem_mjx.config import ConfigError, parse_value


@dataclasses.dataclass(frozen=True)
class EnvBenchResult:
    task: str
    num_envs: int
    steps: int
    repeats: int
    device: str
    compile_s: float
    step_ms: float  # wall time of one batched agent step (all envs)
    env_steps_per_s: float  # agent steps per second, summed over envs
    physics_steps_per_s: float  # physics substeps per second, summed over envs
    physics_steps_per_step: int
    finite: bool
    autoreset: bool = True

    def markdown_row(self) -> str:
        return (
            f"| {self.device} | {self.task} | {self.num_envs} | {'on' if self.autoreset else 'off'} |"
            f" {self.compile_s:.1f} | {self.step_ms:.2f} |"
            f" {self.env_steps_per_s:,.0f} | {self.physics_steps_per_s:,.0f} |"
        )


def device_name() -> str:
    device = jax.devices()[0]
    return f"{device.platform}:{getattr(device, 'device_kind', device.platform)}"


def parse_task_overrides(task: str, raw: dict[str, str]) -> dict[str, Any]:
    """Type ``raw`` string overrides by the task config's field types."""
    try:
        defaults = envs.task_config(task)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    hints = typing.get_type_hints(type(defaults))
    valid = [f.name for f in dataclasses.fields(defaults)]
    out = {}
    for key, value in raw.items():
        if key not in valid:
            raise ConfigError(f"unknown override '{key}' for task '{task}'; valid overrides: {', '.join(valid)}")
        out[key] = parse_value(key, value, hints[key])
    return out


def bench_env(task: str, num_envs: int, steps: int = 100, repeats: int = 5, seed: int = 0,
              autoreset: bool = True, **task_overrides) -> EnvBenchResult:
    """Time ``steps`` batched agent steps of ``task`` over ``num_envs`` envs.

    ``autoreset=False`` leaves out the fresh random reset that the training wrapper draws
    every step (selected only where an episode ended), to measure what it costs.

    Returns:
        An :class:`EnvBenchResult` with the median over ``repeats`` timed calls.
    """
    for name, value in (("num_envs", num_envs), ("steps", steps), ("repeats", repeats)):
        if value <= 0:
            raise ConfigError(f"{name} must be a positive integer, got {value}")
    env = envs.make(task, **task_overrides)
    if autoreset:
        batched = envs.wrap_for_training(env, num_envs)
    else:
        from envs.wrappers import EpisodeWrapper, VmapWrapper

        batched = VmapWrapper(EpisodeWrapper(env), num_envs)
    action_size = env.action_size

    def rollout(state, key):
        def body(carry, _):
            state, key = carry
            key, action_key = jax.random.split(key)
            action = jax.random.uniform(action_key, (num_envs, action_size), minval=-1.0, maxval=1.0)
            state = batched.step(state, action)
            return (state, key), jnp.all(jnp.isfinite(state.obs))

        (state, key), finite = jax.lax.scan(body, (state, key), None, length=steps)
        return state, key, jnp.all(finite)

    key = jax.random.PRNGKey(seed)
    key, reset_key = jax.random.split(key)
    state = jax.device_put(jax.jit(batched.reset)(reset_key))
    key = jax.device_put(key)
    start = time.perf_counter()
    compiled = jax.jit(rollout, donate_argnums=(0,)).lower(state, key).compile()
    compile_s = time.perf_counter() - start

    state, key, finite = compiled(state, key)  # warm-up
    jax.block_until_ready(state)
    all_finite = bool(finite)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        state, key, finite = compiled(state, key)
        jax.block_until_ready((state, finite))
        times.append(time.perf_counter() - start)
        all_finite &= bool(finite)
    seconds = statistics.median(times)
    env_steps_per_s = num_envs * steps / seconds
    return EnvBenchResult(
        task=task,
        num_envs=num_envs,
        steps=steps,
        repeats=repeats,
        device=device_name(),
        compile_s=compile_s,
        step_ms=1000.0 * seconds / steps,
        env_steps_per_s=env_steps_per_s,
        physics_steps_per_s=env_steps_per_s * env.physics_steps_per_step,
        physics_steps_per_step=env.physics_steps_per_step,
        finite=all_finite,
        autoreset=autoreset,
    )


@dataclasses.dataclass(frozen=True)
class TrainBenchResult:
    algo: str
    task: str
    num_envs: int
    seeds: int
    devices: int
    model_size: str
    utd: float
    device: str
    compile_s: float
    chunk_s: float  # median wall time of one steady-state chunk
    steps_per_chunk: int  # agent steps per seed
    updates_per_chunk: int  # gradient updates per seed

    @property
    def env_steps_per_s(self) -> float:
        """Agent steps per second, per seed."""
        return self.steps_per_chunk / self.chunk_s

    @property
    def updates_per_s(self) -> float:
        """Gradient updates per second, per seed."""
        return self.updates_per_chunk / self.chunk_s

    @property
    def hours_per_million(self) -> float:
        """Extrapolated wall time of 1M agent steps (all seeds at once)."""
        return 1e6 / self.env_steps_per_s / 3600.0

    @property
    def step_ms_per_seed(self) -> float:
        """Wall time per agent step per seed: chunk time over (agent steps x seeds)."""
        return 1000.0 * self.chunk_s / (self.steps_per_chunk * self.seeds)

    @property
    def update_ms(self) -> float:
        """Chunk time per update of one seed (planning and physics included)."""
        return 1000.0 * self.chunk_s / self.updates_per_chunk

    def markdown_row(self) -> str:
        return (
            f"| {self.device} | {self.algo} | {self.task} | {self.model_size} | {self.num_envs} | {self.seeds} |"
            f" {self.devices} | {self.utd:g} | {self.compile_s:.1f} | {self.env_steps_per_s:,.1f} |"
            f" {self.updates_per_s:,.1f} | {self.step_ms_per_seed:.3f} | {self.hours_per_million:.2f} |"
        )


def bench_train(cfg, chunks: int = 3) -> TrainBenchResult:
    """Steady-state throughput of the training chunk for ``cfg``.

    The seed phase is shortened to one chunk so that the first (warm-up) chunk covers it and
    its pretraining updates; a second warm-up chunk runs steady state; then ``chunks``
    chunks are timed (median).
    """
    from gem_mjx.config import validate
    from gem_mjx.train import make_env, make_train

    if chunks <= 0:
        raise ConfigError(f"chunks must be a positive integer, got {chunks}")
    validate(cfg)
    env = make_env(cfg)
    steps_per_chunk = max(1, cfg.logging.log_every // cfg.env.num_envs) * cfg.env.num_envs
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed_steps=steps_per_chunk))
    trainer = make_train(cfg, env)
    carry = trainer.init(cfg.train.seed)
    start = time.perf_counter()
    compiled = trainer.chunk.lower(carry).compile()
    compile_s = time.perf_counter() - start
    for _ in range(2):  # seed phase + pretraining, then one steady chunk
        carry, summary = compiled(carry)
    jax.block_until_ready(carry)
    times = []
    for _ in range(chunks):
        start = time.perf_counter()
        carry, summary = compiled(carry)
        jax.block_until_ready((carry, summary))
        times.append(time.perf_counter() - start)
    return TrainBenchResult(
        algo=cfg.train.algo, task=cfg.env.task, num_envs=cfg.env.num_envs, seeds=cfg.train.seeds,
        devices=trainer.mesh.devices.size,
        model_size=cfg.model.size, utd=cfg.train.utd, device=device_name(), compile_s=compile_s,
        chunk_s=statistics.median(times), steps_per_chunk=trainer.steps_per_chunk,
        updates_per_chunk=trainer.updates_per_step * trainer.scan_steps,
    )
