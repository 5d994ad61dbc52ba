"""The single-scan training pipeline.

``make_train(cfg, env)`` returns a :class:`Trainer` whose ``chunk(carry)`` is ONE jitted
``lax.scan`` over ``scan_steps`` steps, each of which, for every seed (``vmap``) and all
``num_envs`` envs at once: plans (or acts randomly in the seed phase), steps MJX physics,
writes the replay buffer, and runs the step's gradient updates as an inner loop. The seed
phase is decided on device from the shared step counter: no updates before ``seed_steps``,
``seed_steps * utd`` pretraining updates at the step that crosses it (the world model and the
Q functions only, unless ``train.pretrain_policies``; no lazy reanalyze), then
``num_envs * utd`` updates per step. The step counter is shared by all seeds (not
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
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

import envs
from gem_mjx import agent as agent_lib
from gem_mjx import math as gm
from gem_mjx import reanalyze as reanalyze_lib
from gem_mjx import replay as replay_lib
from gem_mjx.config import Config, ConfigError
from gem_mjx.planner import DecentralizedPlanResult
from gem_mjx.types import SeedCarry, SeedHealth, TrainCarry
from gem_mjx.world_model import Model

# Uniform(-1, 1) actions of the seed phase are stored with these first-action moments.
_UNIFORM_STD = 1.0 / math.sqrt(3.0)

# Random-action steps before learning on HumanoidBench (the paper: "random walks for 1e4
# total environment steps"); DMC keeps TD-MPC2's max(1000, 5 * episode length).
HUMANOIDBENCH_SEED_STEPS = 10_000


def default_seed_steps(env) -> int:
    """The seed phase of ``env``'s suite when ``train.seed_steps`` is none."""
    if env.suite == "humanoidbench":
        return HUMANOIDBENCH_SEED_STEPS
    return gm.seed_steps(env.episode_length)


@dataclasses.dataclass(frozen=True)
class Trainer:
    cfg: Config
    env: Any
    model: Model
    discount: float
    seed_steps: int
    updates_per_step: int
    pretrain_updates: int
    scan_steps: int  # scan steps per chunk
    replay_rows: int  # rows per env
    mesh: Mesh  # 1-D, axis "seeds"
    health_causes: list[str]  # what SeedHealth.cause indexes: update metric names, then the state (set when traced)
    init: Callable[[int], TrainCarry]  # base seed -> carry on device (seed axis sharded)
    chunk: Callable[[TrainCarry], tuple[TrainCarry, dict]]  # jitted, carry donated
    evaluate: Callable[[TrainCarry, Any], jax.Array]  # jitted: (carry, eval index) -> float[S] mean return
    carry_shapes: Callable[..., TrainCarry]  # (replay_rows=...) -> the carry's shapes and dtypes, nothing allocated
    # The scan step's stages as per-seed functions, for timing each alone (gem-mjx bench train stages=true):
    # "act" (agent, obs, prev_means, key) -> plan; "env_step" (env_state, action) -> env_state;
    # "update" (agent, replay, index, key) -> (agent, replay, metrics), sampling included.
    stages: dict[str, Callable]

    @property
    def steps_per_chunk(self) -> int:
        """Agent steps per seed per chunk."""
        return self.scan_steps * self.cfg.env.num_envs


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


def make_train(cfg: Config, env) -> Trainer:
    num_envs, num_seeds = cfg.env.num_envs, cfg.train.seeds
    mesh = seed_mesh(cfg)
    horizon, batch_size = cfg.planner.horizon, cfg.replay.batch_size
    obs_dim, action_dim = env.observation_size, env.action_size
    model = agent_lib.model_for(cfg, obs_dim, action_dim, env.can_terminate)
    branches = agent_lib.num_branches(cfg)
    reanalyze_every = cfg.agent.reanalyze_interval
    discount = gm.discount_from_episode_length(env.episode_length, cfg.optim.discount_min, cfg.optim.discount_max)
    seed_steps = cfg.train.seed_steps if cfg.train.seed_steps is not None else default_seed_steps(env)
    updates_per_step = int(round(num_envs * cfg.train.utd))
    pretrain_updates = int(round(seed_steps * cfg.train.utd))
    scan_steps = max(1, cfg.logging.log_every // num_envs)
    rows = replay_lib.rows_per_env(cfg.replay.capacity, num_envs)
    train_env = envs.wrap_for_training(env, num_envs)
    eval_env = envs.wrap_for_training(env, cfg.train.eval_episodes)

    # ------------------------------------------------------------------ init
    def init_seed(key, rows=rows) -> SeedCarry:
        key_agent, key_env, key_run = jax.random.split(key, 3)
        key_eval = jax.random.fold_in(key, 10_000)
        env_state = train_env.reset(key_env)
        replay = replay_lib.add_first(replay_lib.init_replay(num_envs, rows, obs_dim, action_dim), env_state.obs)
        return SeedCarry(
            agent=agent_lib.init_agent(key_agent, model, cfg),
            replay=replay,
            env_state=env_state,
            plan_mean=jnp.zeros((num_envs, branches, horizon, action_dim)),
            key=key_run,
            eval_key=key_eval,
            health=SeedHealth(frozen=jnp.zeros((), bool), step=jnp.full((), -1, jnp.int32),
                              cause=jnp.full((), -1, jnp.int32)),
        )

    # Seed-axis specs: every SeedCarry leaf is split over "seeds", the shared counters are
    # replicated; the chunk runs per device on its own seeds (shard_map), with no collectives.
    seeds_spec = P("seeds")
    carry_spec = TrainCarry(seeds=seeds_spec, step=P(), updates=P())
    on_mesh = lambda f, in_specs, out_specs: jax.shard_map(  # noqa: E731
        f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
    init_seeds = jax.jit(on_mesh(jax.vmap(init_seed), (seeds_spec,), seeds_spec))

    def seed_keys(base_seed: int):
        # Seed i of a sweep is the run with seed base + i.
        keys = jnp.stack([jax.random.PRNGKey(base_seed + i) for i in range(num_seeds)])
        return jax.device_put(keys, NamedSharding(mesh, seeds_spec))

    def init(base_seed: int) -> TrainCarry:
        # Committed and replicated, like the chunk's output; two buffers (both are donated).
        zero = lambda: jax.device_put(jnp.zeros((), jnp.int32), NamedSharding(mesh, P()))  # noqa: E731
        return TrainCarry(seeds=init_seeds(seed_keys(base_seed)), step=zero(), updates=zero())

    def carry_shapes(replay_rows: int = rows) -> TrainCarry:
        init = jax.vmap(lambda key: init_seed(key, replay_rows))
        seeds = jax.eval_shape(init, jax.ShapeDtypeStruct((num_seeds, 2), jnp.uint32))
        scalar = jax.ShapeDtypeStruct((), jnp.int32)
        return TrainCarry(seeds=seeds, step=scalar, updates=scalar)

    # ------------------------------------------------------------------ one scan step
    def random_plan(key):
        action = jax.random.uniform(key, (num_envs, action_dim), minval=-1.0, maxval=1.0)
        return DecentralizedPlanResult(
            action=action,
            elite=action,
            mean=jnp.zeros((num_envs, horizon, action_dim)),
            std=jnp.full((num_envs, horizon, action_dim), _UNIFORM_STD),
            value=jnp.zeros(num_envs),
            selected=jnp.zeros(num_envs, jnp.int32),
            branch_values=jnp.zeros((num_envs, branches)),
            branch_means=jnp.zeros((num_envs, branches, horizon, action_dim)),
        )

    def one_update(state, replay, index, key, pretraining=False):
        """One gradient update of one seed: sample a batch (lazy reanalyze due at ``index``,
        never in pretraining), update. ``pretraining`` is shared by all seeds."""
        key_sample, key_update = jax.random.split(key)
        pretraining = jnp.asarray(pretraining, bool)
        batch = replay_lib.sample(replay, key_sample, batch_size, horizon)
        if reanalyze_every > 0:
            key_re = jax.random.fold_in(key_sample, 1)
            replay, batch = jax.lax.cond(
                (index % reanalyze_every == 0) & ~pretraining,
                lambda: reanalyze_lib.reanalyze(state, replay, batch, key_re, model, cfg, discount),
                lambda: (replay, batch),
            )
        train_policies = True if cfg.train.pretrain_policies else ~pretraining
        state, metrics = agent_lib.update(state, batch, key_update, model, cfg, discount, train_policies)
        return state, replay, metrics

    def run_updates(agent_state, replay, n_updates, first_update, pretraining, key):
        """``n_updates`` gradient updates; ``first_update`` and ``pretraining`` (shared by all
        seeds, so that the reanalyze branch stays a real branch under the seed vmap) number the
        first one and say whether these are the pretraining updates."""
        metric_shape = jax.eval_shape(lambda s, k: one_update(s, replay, first_update, k, pretraining)[2],
                                      agent_state, key)
        zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shape)

        def body(i, carry):
            state, replay, total, key = carry
            key, key_step = jax.random.split(key)
            state, replay, metrics = one_update(state, replay, first_update + i, key_step, pretraining)
            return state, replay, jax.tree.map(jnp.add, total, metrics), key

        agent_state, replay, total, _ = jax.lax.fori_loop(0, n_updates, body, (agent_state, replay, zeros, key))
        return agent_state, replay, total

    def seed_step(sc: SeedCarry, step, updates_done):
        key, key_plan, key_random, key_update = jax.random.split(sc.key, 4)
        obs = sc.env_state.obs
        is_first = sc.env_state.info["steps"] == 0
        planning = step >= seed_steps
        plan = jax.lax.cond(
            planning,
            lambda: agent_lib.act(sc.agent, obs, sc.plan_mean, is_first, key_plan, model, cfg, discount),
            lambda: random_plan(key_random),
        )
        env_state = train_env.step(sc.env_state, plan.action)
        info = env_state.info
        replay = replay_lib.add_step(
            sc.replay, reached_obs=info["final_obs"], action=plan.action, reward=env_state.reward,
            terminated=info["terminated"], truncated=info["truncated"], plan_mean=agent_lib.plan_target_mean(plan, cfg),
            plan_std=plan.std[:, 0], planned=planning, done=env_state.done, next_obs=env_state.obs,
            stored=~info["nonfinite"],
        )
        n_updates = updates_at(step)
        agent_state, replay, update_sums = run_updates(sc.agent, replay, n_updates, updates_done, ~planning,
                                                       key_update)
        agent_state, env_state, plan_means, key, health = _freeze_if_nonfinite(
            sc, agent_state, env_state, plan.branch_means, key, update_sums, step)
        done = env_state.done & ~info["nonfinite"]  # a physics blow-up is no episode
        out = {
            "nonfinite": jnp.sum(info["nonfinite"]),
            "episodes": jnp.sum(done),
            "return_sum": jnp.sum(jnp.where(done, info["final_return"], 0.0)),
            "updates": n_updates,
            "update_sums": update_sums,
            "reward_sum": jnp.sum(env_state.reward),
            "term_sums": {k: jnp.sum(v) for k, v in env_state.metrics.items()},
            "planned": jnp.where(planning, num_envs, 0),
            "selected_bc": jnp.where(planning, jnp.sum(plan.selected), 0),
            "branch_value_sums": jnp.where(planning, jnp.sum(plan.branch_values, axis=0), 0.0),
        }
        new = SeedCarry(agent=agent_state, replay=replay, env_state=env_state, plan_mean=plan_means, key=key,
                        eval_key=sc.eval_key, health=health)
        return new, out

    def _freeze_if_nonfinite(sc, agent_state, env_state, plan_means, key, update_sums, step):
        """Freeze a seed at its last finite state once an update metric, its parameters or
        its optimizer state is non-finite. Its replay keeps the (frozen) env's rows: nothing
        reads them again. Sticky: a frozen seed stays frozen."""
        names = sorted(update_sums, key=lambda n: (not n.startswith("loss/"), n))  # losses named first
        finite = [jnp.all(jnp.isfinite(update_sums[n])) for n in names]
        finite.append(_tree_finite((agent_state.params, agent_state.target_qs, agent_state.scale,
                                    agent_state.kl_scale)))
        finite.append(_tree_finite(agent_state.opt_state))
        causes = (*names, "parameters", "optimizer state")
        if health_causes and tuple(health_causes) != causes:
            raise AssertionError(f"health causes changed between traces: {health_causes} vs {causes}")
        health_causes[:] = causes
        bad = ~jnp.stack(finite)
        newly = ~sc.health.frozen & jnp.any(bad)
        frozen = sc.health.frozen | newly
        health = SeedHealth(frozen=frozen, step=jnp.where(newly, step, sc.health.step),
                            cause=jnp.where(newly, jnp.argmax(bad).astype(jnp.int32), sc.health.cause))
        keep = lambda new, old: jax.tree.map(lambda n, o: jnp.where(frozen, o, n), new, old)  # noqa: E731
        return (keep(agent_state, sc.agent), keep(env_state, sc.env_state), keep(plan_means, sc.plan_mean),
                keep(key, sc.key), health)

    health_causes: list[str] = []  # filled when the chunk is traced

    def updates_at(step):
        """Updates of one scan step that starts at ``step`` (the same for every seed)."""
        after = step + num_envs
        return jnp.where(after < seed_steps, 0, jnp.where(step < seed_steps, pretrain_updates, updates_per_step))

    def scan_step(carry: TrainCarry, _):
        seeds, out = jax.vmap(seed_step, in_axes=(0, None, None))(carry.seeds, carry.step, carry.updates)
        new = TrainCarry(seeds=seeds, step=carry.step + num_envs, updates=carry.updates + updates_at(carry.step))
        return new, out

    def chunk(carry: TrainCarry):
        carry, outs = jax.lax.scan(scan_step, carry, None, length=scan_steps)
        # Reduce over the chunk's scan steps on device: per-seed summaries only reach the host.
        updates = jnp.sum(outs["updates"], axis=0)  # [S]
        summary = {
            "train/episodes": jnp.sum(outs["episodes"], axis=0),
            "train/return": jnp.sum(outs["return_sum"], axis=0) / jnp.maximum(jnp.sum(outs["episodes"], axis=0), 1),
            "train/reward": jnp.sum(outs["reward_sum"], axis=0) / (scan_steps * num_envs),
            "train/updates": updates,
            "env/nonfinite_resets": jnp.sum(outs["nonfinite"], axis=0),
        }
        sums = {name: jnp.sum(value, axis=0) for name, value in outs["update_sums"].items()}
        for name, value in sums.items():
            if not name.startswith("gate_count/"):
                summary[name] = value / jnp.maximum(updates, 1)
        for role in ("bc", "reg"):
            if f"gate_count/{role}_targets" in sums:
                passed, targets = sums[f"gate_count/{role}_passed"], sums[f"gate_count/{role}_targets"]
                summary[f"gate/{role}_rate"] = jnp.where(targets > 0, passed / jnp.maximum(targets, 1), jnp.nan)
        for name, value in outs["term_sums"].items():
            summary[name] = jnp.sum(value, axis=0) / (scan_steps * num_envs)
        planned = jnp.sum(outs["planned"], axis=0)
        per_plan = lambda x: jnp.where(planned > 0, x / jnp.maximum(planned, 1), jnp.nan)  # noqa: E731
        values = jnp.sum(outs["branch_value_sums"], axis=0)  # [S, branches]
        if branches == 1:
            summary["plan/value"] = per_plan(values[:, 0])
        else:
            summary["plan/value_s"] = per_plan(values[:, 0])
            summary["plan/value_bc"] = per_plan(values[:, 1])
            summary["plan/selected_bc_frac"] = per_plan(jnp.sum(outs["selected_bc"], axis=0))
        health = carry.seeds.health
        summary.update({"health/frozen": health.frozen, "health/step": health.step, "health/cause": health.cause})
        return carry, summary

    # ------------------------------------------------------------------ evaluation
    def evaluate_seed(sc: SeedCarry, index):
        # Keys from the seed's own stream: seed i evaluates alike in any sweep.
        key_reset, key_run = jax.random.split(jax.random.fold_in(sc.eval_key, index))
        state = eval_env.reset(key_reset)
        n = cfg.train.eval_episodes

        def body(carry, key):
            state, prev_mean, ret, alive = carry
            is_first = state.info["steps"] == 0
            plan = agent_lib.act(sc.agent, state.obs, prev_mean, is_first, key, model, cfg, discount, eval_mode=True)
            state = eval_env.step(state, plan.action)
            ret = ret + alive * state.reward
            alive = alive * (1.0 - state.done.astype(jnp.float32))
            return (state, plan.branch_means, ret, alive), None

        init_carry = (state, jnp.zeros((n, branches, horizon, action_dim)), jnp.zeros(n), jnp.ones(n))
        (_, _, ret, _), _ = jax.lax.scan(body, init_carry, jax.random.split(key_run, env.episode_length))
        return jnp.mean(ret)

    def evaluate(seeds: SeedCarry, index):
        return jax.vmap(evaluate_seed, in_axes=(0, None))(seeds, index)

    evaluate_on_mesh = jax.jit(on_mesh(evaluate, (seeds_spec, P()), seeds_spec))
    return Trainer(
        cfg=cfg, env=env, model=model, discount=discount, seed_steps=seed_steps,
        updates_per_step=updates_per_step, pretrain_updates=pretrain_updates, scan_steps=scan_steps,
        replay_rows=rows, mesh=mesh, health_causes=health_causes, init=init,
        chunk=jax.jit(on_mesh(chunk, (carry_spec,), (carry_spec, seeds_spec)), donate_argnums=0),
        evaluate=lambda carry, index: evaluate_on_mesh(carry.seeds, jnp.int32(index)),
        carry_shapes=carry_shapes,
        stages={
            "act": lambda agent, obs, prev_means, key: agent_lib.act(
                agent, obs, prev_means, jnp.zeros(obs.shape[0], bool), key, model, cfg, discount),
            "env_step": train_env.step,
            "update": one_update,
        },
    )


def _tree_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)
