"""What a job needs of the machine: memory and disk checked before it starts, peak memory after.

:func:`estimate_memory` sizes one seed's device memory by part (replay, networks and
optimizer, envs and warm starts, planning/update workspace); :func:`check_memory_fits` and
:func:`check_disk` refuse a job that would not fit with a ConfigError that names what to
lower; :func:`peak_memory` is what the first chunk actually used (``metrics.jsonl``, ``gem-mjx
bench train``).
"""

from __future__ import annotations

import resource
import shutil
import typing
from pathlib import Path

import jax

from gem_mjx import acting
from gem_mjx import replay as replay_lib
from gem_mjx.config import ConfigError

if typing.TYPE_CHECKING:
    from gem_mjx.train import Trainer


def format_bytes(n: float) -> str:
    """``n`` bytes in the largest binary unit it fills (GiB, MiB, KiB), two decimals."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.2f} {unit}"
    return f"{int(n)} B"


def device_memory_bytes() -> tuple[str, int | None]:
    """The first device's platform and its free bytes (host memory where the device reports
    none, None where that is unknown too)."""
    device = jax.devices()[0]
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if stats and "bytes_limit" in stats:
        return device.platform, int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    try:
        import psutil

        return device.platform, int(psutil.virtual_memory().available)
    except ImportError:
        return device.platform, None


def estimate_memory(trainer: Trainer) -> dict[str, int]:
    """Device bytes one seed needs, by part: the train carry exactly (replay from its row
    layout; networks with target and optimizer state, env batch and planner warm starts from
    the carry's shapes) and the planning/update workspace approximately (the largest of: every
    MPPI sample's latent and hidden activations over the horizon, for the training envs or the
    evaluation episodes; the update's activations over the sampled windows, with gradients)."""
    cfg, seeds, env = trainer.cfg, trainer.cfg.train.seeds, trainer.env
    shapes = trainer.carry_shapes(replay_rows=cfg.planner.horizon + 2).seeds  # replay counted below
    nbytes = lambda tree: sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree)) // seeds  # noqa: E731
    m, p = cfg.model, cfg.planner
    width = m.latent_dim + 2 * m.mlp_dim * max(1, m.num_q // 2)
    samples = p.num_samples * acting.num_branches(cfg) * (p.horizon + 1) * width * 4
    update = 3 * cfg.replay.batch_size * (p.horizon + 1) * (env.observation_size + 4 * width) * 4
    return {
        "replay": replay_lib.replay_bytes(cfg.replay.capacity, cfg.env.num_envs, env.observation_size, env.action_size),
        "networks + optimizer": nbytes(shapes.agent),
        "envs + warm starts": nbytes((shapes.env_state, shapes.plan_mean)),
        "workspace (approx.)": max(samples * max(cfg.env.num_envs, cfg.train.eval_episodes), update),
    }


def check_memory_fits(trainer: Trainer, echo=print, parts: dict[str, int] | None = None) -> int:
    """Refuse a sweep whose estimated memory per device exceeds 90% of what is free there.
    ``parts``: :func:`estimate_memory` of ``trainer`` where the caller has it already."""
    cfg = trainer.cfg
    parts = parts or estimate_memory(trainer)
    per_seed = sum(parts.values())
    devices = trainer.mesh.devices.size
    per_device = per_seed * cfg.train.seeds // devices
    platform, free = device_memory_bytes()
    gib = format_bytes
    echo(f"memory: {gib(per_seed)} per seed (" + ", ".join(f"{k} {gib(v)}" for k, v in parts.items())
         + f") x {cfg.train.seeds // devices} seed(s) per device = {gib(per_device)} on each of {devices} {platform}"
         f" device(s) ({'unknown' if free is None else gib(free)} free)")
    if free is not None and per_device > 0.9 * free:
        fit = int(0.9 * free // per_seed) // 1 * devices
        hint = f"seeds={fit}" if fit >= devices else "a smaller model"
        raise ConfigError(
            f"{cfg.train.seeds} seed(s) need about {gib(per_device)} per device but {gib(free)} is free on {platform};"
            f" choose {hint}, or lower replay.capacity (replay is {gib(parts['replay'])} per seed) or env.num_envs"
        )
    return per_device


def check_disk(trainer: Trainer, run_dir: Path, echo=print, parts: dict[str, int] | None = None) -> None:
    """Refuse a run whose checkpoints (keep + 1 while one is written) would not fit the disk.
    ``parts``: :func:`estimate_memory` of ``trainer`` where the caller has it already."""
    cfg = trainer.cfg
    parts = parts or estimate_memory(trainer)
    per_checkpoint = (parts["networks + optimizer"] + parts["envs + warm starts"]
                      + (parts["replay"] if cfg.checkpoint.save_replay else 0)) * cfg.train.seeds
    need = per_checkpoint * (cfg.checkpoint.keep + 1)
    probe = run_dir.absolute()
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    gib = format_bytes
    if need > free:
        raise ConfigError(f"checkpoints need about {gib(need)} ({cfg.checkpoint.keep} + 1 of {gib(per_checkpoint)})"
                          f" but {gib(free)} is free on {probe}; lower checkpoint.keep, set"
                          " checkpoint.save_replay=false, or free space")


def peak_memory(trainer: Trainer) -> dict:
    """Peak memory after the first chunk: the device's where it reports one (GPU), else the
    host process's peak resident set (CPU, where device memory is host memory)."""
    stats = [d.memory_stats() or {} for d in trainer.mesh.devices.flat]
    peaks = [s.get("peak_bytes_in_use") for s in stats]
    if all(p is not None for p in peaks):
        return {"peak_memory_bytes": int(max(peaks)), "peak_memory_of": "device"}
    return {"peak_memory_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
            "peak_memory_of": "host process"}
