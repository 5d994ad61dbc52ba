"""``gem-mjx record`` and ``logging.record``: a run's agent played into arrays, handed to ``viz``.

This module owns the host's half of a recording: reading the run dir (its config, its
``metrics.jsonl``, the latest checkpoint of a seed), playing evaluation episodes on device
(:func:`make_recorder`, through :func:`gem_mjx.evaluation.unroll`) and bringing them to the
host as a :class:`viz.rollout.Rollout` of numpy arrays. ``viz`` gets only that plain data
(the rollout, the ``metrics.jsonl`` records, the names of the curves, the MuJoCo model) and
writes the ``.rrd``, or the ``.npz`` where rerun-sdk is missing; it imports nothing from
``gem_mjx``. rerun is imported only when a ``.rrd`` is written, so training does not need it.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp

from gem_mjx import config as config_lib
from gem_mjx import evaluation, metrics
from gem_mjx.config import ConfigError
from gem_mjx.host.run_dir import read_metrics
from viz import record as record_lib
from viz import rollout as rollout_lib
from viz.rollout import Rollout


def make_recorder(trainer, episodes: int):
    """A jitted ``record(seed_carry, key) -> dict of arrays`` for one seed (unbatched carry):
    the evaluation episodes of :func:`gem_mjx.evaluation.unroll`, with each step's body poses
    and what the planner chose (the arrays of :class:`viz.rollout.Rollout`)."""
    env, cfg, model = trainer.env, trainer.cfg, trainer.model

    def observe(state, stepped, plan):
        return {"frame": (state.data.xpos, state.data.xquat), "terms": stepped.metrics, "selected": plan.selected,
                "branch_values": plan.branch_values, "first_action_means": plan.branch_means[:, :, 0]}

    def record(seed_carry, key):
        first, out = evaluation.unroll(env, seed_carry.agent, key, episodes, model, cfg, trainer.discount, observe)
        out["xpos"] = jnp.concatenate([first.data.xpos[None], out["frame"][0]])
        out["xquat"] = jnp.concatenate([first.data.xquat[None], out["frame"][1]])
        out["alive"] = jnp.concatenate([jnp.ones((1, episodes), bool), out["alive"]])
        del out["frame"]
        return out

    return jax.jit(record)


def record_rollout(trainer, carry, seed_index: int, episodes: int, key, label: str, recorder=None) -> Rollout:
    """Play ``episodes`` evaluation episodes of seed ``seed_index`` of ``carry``; to host."""
    seed_carry = jax.tree.map(lambda x: x[seed_index], carry.seeds)
    recorder = recorder or make_recorder(trainer, episodes)
    out = jax.device_get(recorder(seed_carry, key))
    cfg = trainer.cfg
    overrides = {k: v for k, v in (("episode_length", cfg.env.episode_length),
                                   ("action_repeat", cfg.env.action_repeat)) if v is not None}
    return Rollout(task=cfg.env.task, env_overrides=overrides, dt=float(trainer.env.dt), algo=cfg.train.algo,
                   label=label, xpos=out["xpos"], xquat=out["xquat"], alive=out["alive"], reward=out["reward"],
                   terms=dict(out["terms"]), selected=out["selected"], branch_values=out["branch_values"],
                   first_action_means=out["first_action_means"])


def write(rollout: Rollout, out: Path, training: list[dict] | None, echo=print, mj_model=None) -> Path:
    """``out`` as ``.rrd`` if rerun is installed, else the arrays as ``out`` with ``.npz``; the
    recorded metrics of the ``training`` records as curves. ``mj_model`` defaults to the
    rollout's task (built only for a ``.rrd``)."""
    if mj_model is None and record_lib.rerun_available():
        import envs

        mj_model = envs.make(rollout.task, **rollout.env_overrides).mj_model
    return record_lib.write(rollout, out, training, mj_model, metrics.names(recorded=True), echo)


def from_npz(npz: str | Path, out: str | Path | None = None, echo=print) -> Path:
    """The ``.rrd`` of an ``.npz`` saved where rerun-sdk was missing (``out``: beside it)."""
    if not record_lib.rerun_available():
        raise ConfigError("converting an .npz needs rerun-sdk: pip install 'gem-mjx[viz]'")
    try:
        rollout, training = rollout_lib.load_npz(npz)
    except rollout_lib.RolloutFileError as err:
        raise ConfigError(str(err)) from None
    return write(rollout, Path(out) if out else Path(npz).with_suffix(".rrd"), training, echo)


def record_run(run_dir: str | Path, episodes: int = 1, seed: int | None = None, out: str | Path | None = None,
               echo=print) -> Path:
    """Play ``episodes`` evaluation episodes of seed ``seed`` (default: the run's first) of
    the run in ``run_dir`` and write them, with the run's training curves, as a recording."""
    from gem_mjx import train as train_lib

    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file():
        raise ConfigError(f"{run_dir} is not a run dir (no config.yaml)")
    if episodes <= 0:
        raise ConfigError(f"episodes must be a positive integer, got {episodes}")
    cfg = config_lib.load_file(run_dir / "config.yaml")
    seeds = range(cfg.train.seed, cfg.train.seed + cfg.train.seeds)
    seed = cfg.train.seed if seed is None else seed
    if seed not in seeds:
        raise ConfigError(f"seed {seed} is not in this run; its seeds are {seeds.start}..{seeds.stop - 1}")
    one = config_lib.apply_mapping(cfg, {"train": {"seeds": 1, "seed": seed, "devices": 1}}, source="record")
    trainer = train_lib.make_train(one, train_lib.make_env(one))
    carry, label = load_agent(trainer, run_dir, seed)
    echo(f"recording {episodes} evaluation episode(s) of seed {seed}: {label}")
    rollout = record_rollout(trainer, carry, 0, episodes, jax.random.PRNGKey(seed + 20_000), label)
    out = Path(out) if out else run_dir / "recordings" / f"seed{seed}.rrd"
    return write(rollout, out, read_metrics(run_dir), echo, trainer.env.mj_model)


def load_agent(trainer, run_dir: Path, seed: int):
    """The agent of ``seed`` from the run's latest checkpoint, or a fresh one, labeled so:
    ``(carry of one seed, label)``."""
    from gem_mjx import train as train_lib
    from gem_mjx.host import checkpoint as checkpoint_lib

    steps = checkpoint_lib.steps_on_disk(run_dir)
    if not steps:
        return trainer.init(seed), f"untrained agent (no checkpoint in {run_dir})"
    # Restore the whole sweep as saved (its shapes), then take this seed out of it.
    cfg = config_lib.load_file(run_dir / "config.yaml")
    cfg = config_lib.apply_mapping(cfg, {"train": {"devices": 1}, "checkpoint": {"save_replay": False}}, source="record")
    sweep = train_lib.make_train(cfg, train_lib.make_env(cfg))
    saved = checkpoint_lib.Checkpoints(run_dir, sweep, cfg.checkpoint.keep, save_replay=False)
    carry, _ = saved.restore(steps[-1], fresh_replay=lambda: None)
    saved.close()
    index = seed - cfg.train.seed
    one = trainer.init(seed)
    played = jax.tree.map(lambda x: x[index:index + 1], carry.seeds.replace(replay=None))
    return one.replace(seeds=played.replace(replay=one.seeds.replay)), f"checkpoint step {steps[-1]}"
