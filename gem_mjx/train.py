"""The single-scan training pipeline: one seed's scan step (:class:`SeedStep`), the chunk's
on-device summary, and the jitted functions of a job over all its seeds (:func:`make_train`).

``make_train(cfg, env)`` returns a :class:`Trainer` whose ``chunk(carry)`` is ONE jitted
``lax.scan`` over ``scan_steps`` steps, each of which, for every seed (``vmap``) and all
``num_envs`` envs at once: plans (or acts randomly in the seed phase), steps MJX physics,
writes the replay buffer, and runs the step's gradient updates as an inner loop. The seed
phase is decided on device from the shared step counter: no updates before ``seed_steps``,
``seed_steps * utd`` pretraining updates at the step that crosses it (the world model and the
Q functions only, unless ``train.pretrain_policies``; no lazy reanalyze), then
``num_envs * utd`` updates per step (:mod:`gem_mjx.schedule`). The step counter is shared by all seeds (not
vmapped), so these branches stay real branches under the seed ``vmap``.

Seeds: seed i of a sweep with base seed B is the run with seed B + i (its own networks,
optimizer, replay, envs and RNG streams, all derived from ``PRNGKey(B + i)``). With D devices
the seed axis is split over a 1-D mesh (``shard_map``): each device runs the same vmapped code
on its S / D seeds, with no communication. A seed that goes non-finite is frozen
(:class:`gem_mjx.types.SeedHealth`) while the others continue.

The host sees only chunk boundaries: metrics, evaluation, progress, logging.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

import envs
from gem_mjx import agent as agent_lib
from gem_mjx import acting, evaluation, gating
from gem_mjx import reanalyze as reanalyze_lib
from gem_mjx import replay as replay_lib
from gem_mjx.config import Config, ConfigError, discount_for
from gem_mjx.planner import DecentralizedPlanResult
from gem_mjx.schedule import Schedule, make_schedule
from gem_mjx.types import SeedCarry, SeedHealth, TrainCarry
from gem_mjx.world_model import WorldModel

# Uniform(-1, 1) actions of the seed phase are stored with these first-action moments.
_UNIFORM_STD = 1.0 / math.sqrt(3.0)


@dataclasses.dataclass(frozen=True)
class Trainer:
    cfg: Config
    env: Any
    model: WorldModel
    discount: float
    schedule: Schedule
    mesh: Mesh  # 1-D, axis "seeds"
    health_causes: Callable[[], tuple[str, ...]]  # what SeedHealth.cause indexes: update metrics, then the state
    init: Callable[[int], TrainCarry]  # base seed -> carry on device (seed axis sharded)
    chunk: Callable[[TrainCarry], tuple[TrainCarry, dict]]  # jitted, carry donated
    evaluate: Callable[[TrainCarry, Any], jax.Array]  # jitted: (carry, eval index) -> float[S] mean return
    # (carry or its ShapeDtypeStructs, with shardings) -> ``evaluate`` compiled ahead of time for such carries
    compile_evaluate: Callable[[TrainCarry], Callable[[TrainCarry, Any], jax.Array]]
    carry_shapes: Callable[..., TrainCarry]  # (replay_rows=...) -> the carry's shapes and dtypes, nothing allocated
    # The scan step's stages as per-seed functions, for timing each alone (gem-mjx bench train stages=true):
    # "act" (agent, obs, prev_means, key) -> plan; "env_step" (env_state, action) -> env_state;
    # "update" (agent, replay, index, key) -> (agent, replay, metrics), sampling included.
    stages: dict[str, Callable]


def make_env(cfg: Config):
    """The task of ``cfg.env`` (unbatched), with its overrides applied."""
    try:
        return envs.make(cfg.env.task, episode_length=cfg.env.episode_length, action_repeat=cfg.env.action_repeat)
    except ValueError as err:
        raise ConfigError(str(err)) from None


def seed_mesh(cfg: Config) -> Mesh:
    """The 1-D mesh the seed axis is split over: ``train.devices`` local devices (all if none)."""
    local = jax.local_devices()
    count = len(local) if cfg.train.devices is None else cfg.train.devices
    if count > len(local):
        raise ConfigError(f"train.devices={count} but only {len(local)} {local[0].platform} device(s) are visible")
    if cfg.train.seeds % count:
        fits = [s for s in range(count, 4 * count + 1, count)]
        raise ConfigError(
            f"train.seeds ({cfg.train.seeds}) must be a multiple of the {count} devices the seeds are split over;"
            f" choose seeds={' or '.join(map(str, fits[:3]))}, or devices= a divisor of {cfg.train.seeds}"
        )
    return Mesh(np.array(local[:count]), ("seeds",))


@dataclasses.dataclass(frozen=True)
class SeedStep:
    """One seed's share of the training pipeline: its initial carry, one scan step, its
    updates and its evaluation, as pure functions of unbatched state (``make_train`` vmaps
    them over seeds and shards them over devices)."""

    cfg: Config
    env: Any  # unbatched, for evaluation
    train_env: Any  # num_envs copies with auto-reset
    model: WorldModel
    discount: float
    schedule: Schedule

    @property
    def num_envs(self) -> int:
        return self.cfg.env.num_envs

    @property
    def branches(self) -> int:
        return acting.num_branches(self.cfg)

    def plan_shape(self) -> tuple[int, ...]:
        return (self.num_envs, self.branches, self.cfg.planner.horizon, self.env.action_size)

    def init(self, key, rows: int | None = None) -> SeedCarry:
        key_agent, key_env, key_run = jax.random.split(key, 3)
        rows = self.schedule.replay_rows if rows is None else rows
        env_state = self.train_env.reset(key_env)
        empty = replay_lib.init_replay(self.num_envs, rows, self.env.observation_size, self.env.action_size)
        return SeedCarry(
            agent=agent_lib.init_agent(key_agent, self.model, self.cfg),
            replay=replay_lib.add_first(empty, env_state.obs),
            env_state=env_state,
            plan_mean=jnp.zeros(self.plan_shape()),
            key=key_run,
            eval_key=jax.random.fold_in(key, 10_000),
            health=SeedHealth(frozen=jnp.zeros((), bool), step=jnp.full((), -1, jnp.int32),
                              cause=jnp.full((), -1, jnp.int32)),
        )

    def random_plan(self, key) -> DecentralizedPlanResult:
        """The seed phase's uniform random actions, stored with their first-action moments."""
        n, branches, horizon, action_dim = self.plan_shape()
        action = jax.random.uniform(key, (n, action_dim), minval=-1.0, maxval=1.0)
        return DecentralizedPlanResult(
            action=action, elite=action, mean=jnp.zeros((n, horizon, action_dim)),
            std=jnp.full((n, horizon, action_dim), _UNIFORM_STD), value=jnp.zeros(n),
            selected=jnp.zeros(n, jnp.int32), branch_values=jnp.zeros((n, branches)),
            branch_means=jnp.zeros(self.plan_shape()),
        )

    def act(self, agent, obs, prev_means, is_first, key, eval_mode: bool = False):
        return acting.act(agent, obs, prev_means, is_first, key, self.model, self.cfg, self.discount, eval_mode)

    def one_update(self, state, replay, index, key, pretraining=False):
        """One gradient update: sample a batch (lazy reanalyze due at ``index``, never in
        pretraining), update. ``pretraining`` is shared by all seeds."""
        cfg = self.cfg
        key_sample, key_update = jax.random.split(key)
        pretraining = jnp.asarray(pretraining, bool)
        batch = replay_lib.sample(replay, key_sample, cfg.replay.batch_size, cfg.planner.horizon)
        every = cfg.agent.reanalyze_interval
        if every > 0:
            key_re = jax.random.fold_in(key_sample, 1)
            replay, batch = jax.lax.cond(
                (index % every == 0) & ~pretraining,
                lambda: reanalyze_lib.reanalyze(state, replay, batch, key_re, self.model, cfg, self.discount),
                lambda: (replay, batch),
            )
        train_policies = True if cfg.train.pretrain_policies else ~pretraining
        state, metrics = agent_lib.update(state, batch, key_update, self.model, cfg, self.discount, train_policies)
        return state, replay, metrics

    def run_updates(self, agent_state, replay, n_updates, first_update, pretraining, key):
        """``n_updates`` gradient updates, their metrics summed; ``first_update`` and
        ``pretraining`` are shared by all seeds, so that the reanalyze branch stays a real
        branch under the seed vmap."""
        # Jitted, so that the loop body reuses the trace that gave the metrics' shapes: the
        # update is traced once (a nested jit is inlined when XLA compiles the chunk).
        update = jax.jit(self.one_update)
        first_update = jnp.asarray(first_update, jnp.int32)
        metric_shape = jax.eval_shape(update, agent_state, replay, first_update, key, pretraining)[2]
        zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shape)

        def body(i, carry):
            state, replay, total, key = carry
            key, key_step = jax.random.split(key)
            state, replay, metrics = update(state, replay, first_update + i, key_step, pretraining)
            return state, replay, jax.tree.map(jnp.add, total, metrics), key

        agent_state, replay, total, _ = jax.lax.fori_loop(0, n_updates, body, (agent_state, replay, zeros, key))
        return agent_state, replay, total

    def step(self, sc: SeedCarry, step, updates_done):
        """One scan step of one seed: act (plan, or random in the seed phase), step the envs,
        store the transition, run the step's updates. Returns (carry, per-step sums)."""
        key, key_plan, key_random, key_update = jax.random.split(sc.key, 4)
        is_first = sc.env_state.info["steps"] == 0
        planning = step >= self.schedule.seed_steps
        plan = jax.lax.cond(planning, lambda: self.act(sc.agent, sc.env_state.obs, sc.plan_mean, is_first, key_plan),
                            lambda: self.random_plan(key_random))
        env_state = self.train_env.step(sc.env_state, plan.action)
        info = env_state.info
        replay = replay_lib.add_step(
            sc.replay, reached_obs=info["final_obs"], action=plan.action, reward=env_state.reward,
            terminated=info["terminated"], truncated=info["truncated"],
            plan_mean=acting.plan_target_mean(plan, self.cfg), plan_std=plan.std[:, 0], planned=planning,
            done=env_state.done, next_obs=env_state.obs, stored=~info["nonfinite"],
        )
        n_updates = self.schedule.updates_at(step)
        agent_state, replay, update_sums = self.run_updates(sc.agent, replay, n_updates, updates_done, ~planning,
                                                            key_update)
        new = SeedCarry(agent=agent_state, replay=replay, env_state=env_state, plan_mean=plan.branch_means, key=key,
                        eval_key=sc.eval_key, health=sc.health)
        new = freeze_if_nonfinite(sc, new, update_sums, step)
        done = env_state.done & ~info["nonfinite"]  # a physics blow-up is no episode
        return new, {
            "nonfinite": jnp.sum(info["nonfinite"]),
            "episodes": jnp.sum(done),
            "return_sum": jnp.sum(jnp.where(done, info["final_return"], 0.0)),
            "updates": n_updates,
            "update_sums": update_sums,
            "reward_sum": jnp.sum(env_state.reward),
            "term_sums": {k: jnp.sum(v) for k, v in env_state.metrics.items()},
            "planned": jnp.where(planning, self.num_envs, 0),
            "selected_bc": jnp.where(planning, jnp.sum(plan.selected), 0),
            "branch_value_sums": jnp.where(planning, jnp.sum(plan.branch_values, axis=0), 0.0),
        }

    def evaluate(self, sc: SeedCarry, index):
        """Mean return of ``train.eval_episodes`` episodes; keys from the seed's own stream, so
        that seed i evaluates alike in any sweep."""
        key = jax.random.fold_in(sc.eval_key, index)
        return evaluation.mean_return(self.env, sc.agent, key, self.cfg.train.eval_episodes, self.model, self.cfg,
                                      self.discount)


def freeze_if_nonfinite(old: SeedCarry, new: SeedCarry, update_sums, step) -> SeedCarry:
    """Freeze a seed at its last finite state once an update metric, its parameters or its
    optimizer state is non-finite. Its replay keeps the (frozen) env's rows: nothing reads
    them again. Sticky: a frozen seed stays frozen."""
    agent = new.agent
    finite = [jnp.all(jnp.isfinite(update_sums[n])) for n in health_causes_of(update_sums)[:-2]]
    finite.append(_tree_finite((agent.params, agent.target_qs, agent.scale, agent.kl_scale)))
    finite.append(_tree_finite(agent.opt_state))
    bad = ~jnp.stack(finite)
    newly = ~old.health.frozen & jnp.any(bad)
    frozen = old.health.frozen | newly
    health = SeedHealth(frozen=frozen, step=jnp.where(newly, step, old.health.step),
                        cause=jnp.where(newly, jnp.argmax(bad).astype(jnp.int32), old.health.cause))
    keep = lambda n, o: jax.tree.map(lambda x, y: jnp.where(frozen, y, x), n, o)  # noqa: E731
    return new.replace(agent=keep(new.agent, old.agent), env_state=keep(new.env_state, old.env_state),
                       plan_mean=keep(new.plan_mean, old.plan_mean), key=keep(new.key, old.key), health=health)


def chunk_summary(outs, health: SeedHealth, steps_per_chunk: int, branches: int) -> dict:
    """Per-seed summaries of a chunk's scan steps (leaves [T, S, ...] -> [S]), on device: the
    update metrics' means, the gate rates, episode and reward statistics, the planner's
    branch values and selection, and the seeds' health."""
    updates = jnp.sum(outs["updates"], axis=0)  # [S]
    episodes = jnp.sum(outs["episodes"], axis=0)
    summary = {
        "train/episodes": episodes,
        "train/return": jnp.sum(outs["return_sum"], axis=0) / jnp.maximum(episodes, 1),
        "train/reward": jnp.sum(outs["reward_sum"], axis=0) / steps_per_chunk,
        "train/updates": updates,
        "env/nonfinite_resets": jnp.sum(outs["nonfinite"], axis=0),
    }
    sums = {name: jnp.sum(value, axis=0) for name, value in outs["update_sums"].items()}
    summary.update({name: value / jnp.maximum(updates, 1) for name, value in sums.items() if not gating.is_count(name)})
    summary.update(gating.rates(sums))
    summary.update({name: jnp.sum(value, axis=0) / steps_per_chunk for name, value in outs["term_sums"].items()})
    planned = jnp.sum(outs["planned"], axis=0)
    per_plan = lambda x: jnp.where(planned > 0, x / jnp.maximum(planned, 1), jnp.nan)  # noqa: E731
    values = jnp.sum(outs["branch_value_sums"], axis=0)  # [S, branches]
    if branches == 1:
        summary["plan/value"] = per_plan(values[:, 0])
    else:
        summary["plan/value_s"] = per_plan(values[:, 0])
        summary["plan/value_bc"] = per_plan(values[:, 1])
        summary["plan/selected_bc_frac"] = per_plan(jnp.sum(outs["selected_bc"], axis=0))
    summary.update({"health/frozen": health.frozen, "health/step": health.step, "health/cause": health.cause})
    return summary


def make_train(cfg: Config, env) -> Trainer:
    """The jitted training functions of ``cfg`` on ``env`` (unbatched), seeds vmapped and
    sharded over :func:`seed_mesh`."""
    mesh = seed_mesh(cfg)
    model = agent_lib.model_for(cfg, env.observation_size, env.action_size, env.can_terminate)
    discount = discount_for(cfg, env.episode_length)
    schedule = make_schedule(cfg, env)
    seed = SeedStep(cfg, env, envs.wrap_for_training(env, cfg.env.num_envs), model, discount, schedule)
    init, carry_shapes = _make_init(seed, mesh, cfg.train.seeds)
    evaluate, compile_evaluate = _make_evaluate(seed, mesh)
    return Trainer(
        cfg=cfg, env=env, model=model, discount=discount, schedule=schedule, mesh=mesh,
        health_causes=_make_health_causes(seed, carry_shapes), init=init, chunk=_make_chunk(seed, mesh),
        evaluate=evaluate, compile_evaluate=compile_evaluate, carry_shapes=carry_shapes, stages=_stages(seed),
    )


# Seed-axis specs: every SeedCarry leaf is split over "seeds", the shared counters are
# replicated; the chunk runs per device on its own seeds (shard_map), with no collectives.
_SEEDS_SPEC = P("seeds")
_CARRY_SPEC = TrainCarry(seeds=_SEEDS_SPEC, step=P(), updates=P())


def _on_mesh(mesh: Mesh, f, in_specs, out_specs):
    """``f`` run per device on its share of the seed axis of ``mesh``."""
    return jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)


def _make_init(seed: SeedStep, mesh: Mesh, num_seeds: int):
    """``init(base_seed) -> TrainCarry`` on ``mesh``, and ``carry_shapes(replay_rows)``."""
    init_seeds = jax.jit(_on_mesh(mesh, jax.vmap(seed.init), (_SEEDS_SPEC,), _SEEDS_SPEC))

    def init(base_seed: int) -> TrainCarry:
        # Seed i of a sweep is the run with seed base + i. The counters are committed and
        # replicated, like the chunk's output; two buffers (both are donated).
        keys = jnp.stack([jax.random.PRNGKey(base_seed + i) for i in range(num_seeds)])
        zero = lambda: jax.device_put(jnp.zeros((), jnp.int32), NamedSharding(mesh, P()))  # noqa: E731
        return TrainCarry(seeds=init_seeds(jax.device_put(keys, NamedSharding(mesh, _SEEDS_SPEC))), step=zero(),
                          updates=zero())

    def carry_shapes(replay_rows: int = seed.schedule.replay_rows) -> TrainCarry:
        seeds = jax.eval_shape(jax.vmap(lambda key: seed.init(key, replay_rows)),
                               jax.ShapeDtypeStruct((num_seeds, 2), jnp.uint32))
        scalar = jax.ShapeDtypeStruct((), jnp.int32)
        return TrainCarry(seeds=seeds, step=scalar, updates=scalar)

    return init, carry_shapes


def _make_chunk(seed: SeedStep, mesh: Mesh):
    """The jitted ``chunk(carry) -> (carry, summary)`` (carry donated): ``scan_steps`` scan
    steps of every seed, reduced on device to one summary per seed."""
    schedule = seed.schedule

    def scan_step(carry: TrainCarry, _):
        seeds, out = jax.vmap(seed.step, in_axes=(0, None, None))(carry.seeds, carry.step, carry.updates)
        updates = carry.updates + schedule.updates_at(carry.step)  # the same for every seed
        return TrainCarry(seeds=seeds, step=carry.step + seed.num_envs, updates=updates), out

    def chunk(carry: TrainCarry):
        carry, outs = jax.lax.scan(scan_step, carry, None, length=schedule.scan_steps)
        # Reduced over the chunk's scan steps on device: per-seed summaries only reach the host.
        return carry, chunk_summary(outs, carry.seeds.health, schedule.steps_per_chunk, seed.branches)

    return jax.jit(_on_mesh(mesh, chunk, (_CARRY_SPEC,), (_CARRY_SPEC, _SEEDS_SPEC)), donate_argnums=0)


def _make_health_causes(seed: SeedStep, carry_shapes) -> Callable[[], tuple[str, ...]]:
    """What ``SeedHealth.cause`` indexes, computed once, when first asked for."""

    @functools.cache
    def health_causes() -> tuple[str, ...]:
        # The update's metric names from its shapes alone (traced, not run): only asked for
        # when a seed froze.
        per_seed = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), carry_shapes().seeds)
        metrics = jax.eval_shape(lambda sc, k: seed.one_update(sc.agent, sc.replay, 0, k)[2], per_seed,
                                 jax.random.PRNGKey(0))
        return health_causes_of(metrics)

    return health_causes


def _make_evaluate(seed: SeedStep, mesh: Mesh):
    """``evaluate(carry, index)`` (jitted) and ``compile_evaluate(carry_like)`` (ahead of time)."""
    evaluate = jax.jit(_on_mesh(mesh, jax.vmap(seed.evaluate, in_axes=(0, None)), (_SEEDS_SPEC, P()), _SEEDS_SPEC))

    def compile_evaluate(carry_like: TrainCarry):
        compiled = evaluate.lower(carry_like.seeds, jax.ShapeDtypeStruct((), jnp.int32)).compile()
        return lambda carry, index: compiled(carry.seeds, jnp.int32(index))

    return (lambda carry, index: evaluate(carry.seeds, jnp.int32(index))), compile_evaluate


def _stages(seed: SeedStep) -> dict[str, Callable]:
    """The scan step's stages as per-seed functions, for timing each alone (``Trainer.stages``)."""
    return {
        "act": lambda agent, obs, prev_means, key: seed.act(agent, obs, prev_means, jnp.zeros(obs.shape[0], bool), key),
        "env_step": seed.train_env.step,
        "update": seed.one_update,
    }


def health_causes_of(update_metrics) -> tuple[str, ...]:
    """What ``SeedHealth.cause`` indexes: the update's metric names (losses first), then the
    parameters and the optimizer state."""
    names = sorted(update_metrics, key=lambda n: (not n.startswith("loss/"), n))
    return (*names, "parameters", "optimizer state")


def _tree_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)
