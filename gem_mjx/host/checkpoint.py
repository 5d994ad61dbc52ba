"""Orbax checkpoints of the whole train carry, for exact resume.

``RUN_DIR/checkpoints/<step>/`` holds, for every seed: parameters, target networks,
optimizer states, Q scales, RNG keys, env states, planner warm starts, seed health, the
shared step and update counters, and (``checkpoint.save_replay``, default on) the replay
buffer; plus a JSON item with the host loop's state (evaluations done, next evaluation,
wall time) and the gem-mjx version and config it was written with.

Writes go through Orbax's ``CheckpointManager``: asynchronous (the arrays are copied off the
device, then written while training continues), into a temporary directory that is renamed
when complete, so a crash mid-write leaves the previous checkpoint as the latest usable one.
The last ``checkpoint.keep`` are kept.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

import gem_mjx
from gem_mjx.config import ConfigError
from gem_mjx.types import TrainCarry


class CheckpointError(RuntimeError):
    """A checkpoint could not be written (the previous one is kept)."""


def checkpoint_dir(run_dir: str | Path) -> Path:
    return Path(run_dir).absolute() / "checkpoints"


def steps_on_disk(run_dir: str | Path) -> list[int]:
    """Steps of the complete checkpoints in ``run_dir``, oldest first (temporaries ignored)."""
    root = checkpoint_dir(run_dir)
    if not root.is_dir():
        return []
    return sorted(int(p.name) for p in root.iterdir() if p.is_dir() and p.name.isdigit())


class Checkpoints:
    """Save and restore the carry of one run's trainer."""

    def __init__(self, run_dir: str | Path, trainer, keep: int, save_replay: bool):
        self.trainer, self.save_replay = trainer, save_replay
        options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True, enable_async_checkpointing=True)
        self.root = checkpoint_dir(run_dir)
        self.manager = ocp.CheckpointManager(self.root, options=options)

    def _split(self, carry: TrainCarry):
        """(state without replay, replay) — the replay is its own item, so it can be left out.
        Zero-size arrays (e.g. MJX's ``act`` without actuator states) are left out too: Orbax
        cannot save them, and restoring rebuilds them from the shapes."""
        drop_empty = lambda tree: jax.tree.map(lambda x: None if x.size == 0 else x, tree)  # noqa: E731
        return drop_empty(carry.replace(seeds=carry.seeds.replace(replay=None))), drop_empty(carry.seeds.replay)

    def save(self, step: int, carry: TrainCarry, host: dict) -> None:
        state, replay = self._split(carry)
        items = {"state": ocp.args.StandardSave(state), "host": ocp.args.JsonSave(
            {**host, "version": gem_mjx.__version__, "save_replay": self.save_replay})}
        if self.save_replay:
            items["replay"] = ocp.args.StandardSave(replay)
        try:
            self.manager.wait_until_finished()  # the previous async write must have landed
            self.manager.save(step, args=ocp.args.Composite(**items), force=True)
        except Exception as err:  # disk full, permissions, ...: the last complete one stays
            raise CheckpointError(f"writing checkpoint {self.root / str(step)} failed: {err}") from err

    def wait(self) -> None:
        try:
            self.manager.wait_until_finished()
        except Exception as err:
            raise CheckpointError(f"finishing the checkpoint write in {self.root} failed: {err}") from err

    def close(self) -> None:
        self.manager.close()

    def _abstract(self, split: bool = True):
        """Shapes, dtypes and shardings of the carry, nothing allocated."""
        trainer = self.trainer
        shapes = trainer.carry_shapes()
        mesh = trainer.mesh
        seeds_sharding, replicated = NamedSharding(mesh, P("seeds")), NamedSharding(mesh, P())
        with_sharding = lambda tree, sharding: jax.tree.map(  # noqa: E731
            lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sharding), tree)
        seeds = with_sharding(shapes.seeds, seeds_sharding)
        carry = TrainCarry(seeds=seeds, step=with_sharding(shapes.step, replicated),
                           updates=with_sharding(shapes.updates, replicated))
        return self._split(carry) if split else carry

    def restore(self, step: int, fresh_replay=None) -> tuple[TrainCarry, dict]:
        """The carry saved at ``step`` and its host state. Without a saved replay buffer the
        replay of ``fresh_replay()`` is used (the run then resumes, but not exactly)."""
        path = self.root / str(step)
        state_shape, replay_shape = self._abstract()
        try:
            host = self.manager.restore(step, args=ocp.args.Composite(host=ocp.args.JsonRestore()))["host"]
        except Exception as err:
            raise ConfigError(f"checkpoint {path} is unreadable ({type(err).__name__}); {self._older(step)}") from None
        if host.get("version") != gem_mjx.__version__:
            raise ConfigError(f"checkpoint {path} was written by gem-mjx {host.get('version')}, this is"
                              f" {gem_mjx.__version__}; resume it with that version")
        items = {"state": ocp.args.StandardRestore(state_shape)}
        if host.get("save_replay"):
            items["replay"] = ocp.args.StandardRestore(replay_shape)
        try:
            restored = self.manager.restore(step, args=ocp.args.Composite(**items))
        except Exception as err:
            raise ConfigError(f"checkpoint {path} is unreadable or does not match this config"
                              f" ({type(err).__name__}: {str(err).splitlines()[0][:200]}); {self._older(step)}") from None
        full = self._abstract(split=False)
        state = _fill_empty(full.replace(seeds=full.seeds.replace(replay=None)), restored["state"])
        if host.get("save_replay"):
            replay = _fill_empty(full.seeds.replay, restored["replay"])
        else:
            replay = fresh_replay()
        return state.replace(seeds=state.seeds.replace(replay=replay)), host

    def _older(self, step: int) -> str:
        older = [s for s in steps_on_disk(self.root.parent) if s < step]
        if not older:
            return "no older checkpoint exists"
        return f"an older one exists: add resume_step={older[-1]}"


def _fill_empty(abstract, restored):
    """``restored`` (saved without its zero-size leaves) with those leaves rebuilt as empty
    arrays of ``abstract``'s shapes, dtypes and shardings."""
    leaves, treedef = jax.tree.flatten(abstract)
    kept = iter(jax.tree.leaves(restored))
    out = [jax.device_put(jnp.zeros(a.shape, a.dtype), a.sharding) if a.size == 0 else next(kept) for a in leaves]
    return jax.tree.unflatten(treedef, out)
