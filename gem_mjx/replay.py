"""On-device ring buffer of per-env observation streams, and sub-trajectory sampling.

Layout (one seed; the seed axis, if any, is added by ``vmap``): every field is
``[num_envs, rows, ...]``. Each row holds one observation, stored once, together with the
transition that led to it: the action taken in the previous row's observation, its reward,
whether the episode terminated or was truncated on arriving here, and the planner's
first-action (mean, std) for that action, with ``planned`` false where no planner chose it
(the seed phase's random actions: there is no planning distribution to distill). A row with ``first=True`` starts an episode (its
action fields are zeros). An agent step writes one row per env, and one more where the
episode ended: the observation it reached (``final_obs``) and the next episode's first.

A sample is ``H + 1`` consecutive rows of one env: ``obs[0..H]`` and the ``H`` transitions
between them. ``mask[t]`` is 1 while transition ``t`` stays inside the episode of
``obs[0]`` (no ``first`` row in ``1..t+1``); masked steps are left out of every loss.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ReplayState:
    obs: jax.Array  # float32[N, R, obs]
    action: jax.Array  # float32[N, R, A]
    reward: jax.Array  # float32[N, R]
    terminated: jax.Array  # bool[N, R]
    truncated: jax.Array  # bool[N, R]
    first: jax.Array  # bool[N, R]
    plan_mean: jax.Array  # float32[N, R, A]
    plan_std: jax.Array  # float32[N, R, A]
    planned: jax.Array  # bool[N, R] the action came from the planner
    written: jax.Array  # int32[N] rows written so far (absolute, not modulo R)

    @property
    def rows(self) -> int:
        return self.obs.shape[1]


@struct.dataclass
class Batch:
    """Sub-trajectories, time-major."""

    obs: jax.Array  # float32[H+1, B, obs]
    action: jax.Array  # float32[H, B, A]
    reward: jax.Array  # float32[H, B]
    terminated: jax.Array  # bool[H, B]
    plan_mean: jax.Array  # float32[H, B, A]
    plan_std: jax.Array  # float32[H, B, A]
    planned: jax.Array  # bool[H, B] transition t's (plan_mean, plan_std) is a real plan
    mask: jax.Array  # float32[H, B]
    env: jax.Array  # int32[B] env stream of each sub-trajectory
    start: jax.Array  # int32[B] its first row (of obs[0]) in that stream, modulo rows


def rows_per_env(capacity: int, num_envs: int) -> int:
    """Rows each env's stream gets for a total capacity of ``capacity`` env steps."""
    return max(1, -(-int(capacity) // int(num_envs)))


def replay_bytes(capacity: int, num_envs: int, obs_dim: int, action_dim: int) -> int:
    rows = rows_per_env(capacity, num_envs) * num_envs
    per_row = 4 * (obs_dim + 3 * action_dim + 1) + 4  # float32 fields + four bool flags
    return rows * per_row + 4 * num_envs


def init_replay(num_envs: int, rows: int, obs_dim: int, action_dim: int) -> ReplayState:
    f32 = lambda *shape: jnp.zeros(shape, jnp.float32)  # noqa: E731
    flag = lambda: jnp.zeros((num_envs, rows), jnp.bool_)  # noqa: E731
    return ReplayState(
        obs=f32(num_envs, rows, obs_dim),
        action=f32(num_envs, rows, action_dim),
        reward=f32(num_envs, rows),
        terminated=flag(),
        truncated=flag(),
        first=flag(),
        plan_mean=f32(num_envs, rows, action_dim),
        plan_std=f32(num_envs, rows, action_dim),
        planned=flag(),
        written=jnp.zeros(num_envs, jnp.int32),
    )


def _write(state: ReplayState, slot, row: dict) -> ReplayState:
    """Write ``row`` at ``slot`` of every env; a slot of ``rows`` (out of range) writes nothing."""
    envs = jnp.arange(state.written.shape[0])
    return state.replace(**{name: getattr(state, name).at[envs, slot].set(value, mode="drop")
                            for name, value in row.items()})


def _episode_start_row(obs, action_dim: int) -> dict:
    n = obs.shape[0]
    zeros_a = jnp.zeros((n, action_dim))
    no = jnp.zeros(n, bool)
    return {"obs": obs, "action": zeros_a, "reward": jnp.zeros(n), "terminated": no, "truncated": no,
            "first": jnp.ones(n, bool), "plan_mean": zeros_a, "plan_std": zeros_a, "planned": no}


def add_first(state: ReplayState, obs) -> ReplayState:
    """Start every env's stream with its reset observation ``obs`` float[N, obs]."""
    row = _episode_start_row(obs, state.action.shape[-1])
    return _write(state, state.written % state.rows, row).replace(written=state.written + 1)


def add_step(state: ReplayState, *, reached_obs, action, reward, terminated, truncated, plan_mean, plan_std,
             planned, done, next_obs, stored=None) -> ReplayState:
    """Append one agent step of all envs.

    Args:
        reached_obs: float[N, obs] observation the step reached (``info["final_obs"]``).
        action, plan_mean, plan_std: float[N, A]; reward float[N]; terminated, truncated,
            done: bool[N]; planned: bool[] or bool[N], whether the planner chose ``action``.
        next_obs: float[N, obs] observation the envs continue from (the reset one where done).
        stored: bool[N] or None (all): where false the step is left out (its physics went
            non-finite) and only the next episode's first row is written.
    """
    n, a = action.shape
    stored = jnp.ones(n, bool) if stored is None else stored
    first_slot = jnp.where(stored, state.written % state.rows, state.rows)  # out of range: not written
    reset_slot = jnp.where(done & stored, state.written + 1, state.written) % state.rows
    reset_row = _episode_start_row(next_obs, a)
    step_row = {
        "obs": reached_obs, "action": action, "reward": reward, "terminated": terminated, "truncated": truncated,
        "first": jnp.zeros(n, bool), "plan_mean": plan_mean, "plan_std": plan_std,
        "planned": jnp.broadcast_to(planned, (n,)),
    }
    # Where not done, the reset row lands on the step row's slot and is overwritten next.
    state = _write(state, reset_slot, reset_row)
    state = _write(state, first_slot, step_row)
    return state.replace(written=state.written + jnp.where(stored, 1 + done.astype(jnp.int32), 1))


def sample(state: ReplayState, key, batch_size: int, horizon: int) -> Batch:
    """``batch_size`` windows of ``horizon + 1`` rows, uniform over envs and valid starts."""
    num_envs, rows = state.written.shape[0], state.rows
    if horizon + 1 > rows:
        raise ValueError(f"replay holds {rows} rows per env, fewer than horizon + 1 = {horizon + 1}")
    key_env, key_start = jax.random.split(key)
    env = jax.random.randint(key_env, (batch_size,), 0, num_envs)
    written = state.written[env]
    oldest = jnp.maximum(0, written - rows)
    last_start = written - horizon - 1  # inclusive
    span = jnp.maximum(last_start - oldest + 1, 1)
    start = oldest + jax.random.randint(key_start, (batch_size,), 0, 2**30) % span
    enough = last_start >= oldest
    index = (start[None, :] + jnp.arange(horizon + 1)[:, None]) % rows  # [H+1, B]
    take = lambda field: field[env[None, :], index]  # noqa: E731
    first = take(state.first)
    inside = jnp.cumprod(~first[1:], axis=0).astype(jnp.float32) * enough[None, :]
    return Batch(
        obs=take(state.obs),
        action=take(state.action)[1:],
        reward=take(state.reward)[1:],
        terminated=take(state.terminated)[1:],
        plan_mean=take(state.plan_mean)[1:],
        plan_std=take(state.plan_std)[1:],
        planned=take(state.planned)[1:],
        mask=inside,
        env=env,
        start=index[0],
    )
