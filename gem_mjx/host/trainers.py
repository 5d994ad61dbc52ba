"""The trainers of this process, kept by the part of the config their device programs read.

A second job in one process whose compiled programs would be the same as an earlier job's (a
resume, the same job with more steps or another run dir, a sweep's runs in one notebook)
reuses that job's :class:`~gem_mjx.train.Trainer`: its jitted functions are traced, lowered and
compiled once. Tracing and lowering alone were about 30 s of a tiny job's 80 on a 2-core CPU
with every program in the persistent compilation cache (2026-12-22).

The fields in :data:`HOST_ONLY` are read by the host loop only (how long to train, where to
write, when to evaluate or checkpoint, the base seed, which ``init`` takes as an argument);
every other field may change a compiled program and is part of the key.
tests/test_trainers.py checks that no module that builds a device program reads them.
"""

from __future__ import annotations

import collections
import dataclasses

from gem_mjx.config import Config
from gem_mjx.host.resources import estimate_memory
from gem_mjx.train import Trainer, make_env, make_train

# Section -> fields that no compiled program reads; None: fields of Config itself.
HOST_ONLY: dict[str | None, tuple[str, ...]] = {
    "train": ("steps", "seed", "eval_every"),
    "logging": ("run_dir", "progress", "record"),
    "checkpoint": ("checkpoint_every", "keep", "save_replay"),
    None: ("preset",),
}

# A few trainers at most: each holds its compiled programs (tiny on a CPU, the whole update and
# plan of a large model on a GPU).
MAX_KEPT = 4
_kept: collections.OrderedDict[Config, tuple[Trainer, dict[str, int]]] = collections.OrderedDict()


def program_key(cfg: Config) -> Config:
    """``cfg`` with every host-only field at its default: equal keys, equal compiled programs."""
    defaults = Config()
    sections = {}
    for section, names in HOST_ONLY.items():
        if section is None:
            continue
        default = getattr(defaults, section)
        sections[section] = dataclasses.replace(getattr(cfg, section), **{n: getattr(default, n) for n in names})
    top = {n: getattr(defaults, n) for n in HOST_ONLY[None]}
    return dataclasses.replace(cfg, **sections, **top)


def trainer_for(cfg: Config) -> tuple[Trainer, dict[str, int]]:
    """The trainer of ``cfg`` (its ``cfg`` field is ``cfg`` itself) and its memory estimate,
    built once per :func:`program_key`."""
    key = program_key(cfg)
    if key in _kept:
        _kept.move_to_end(key)
    else:
        trainer = make_train(cfg, make_env(cfg))
        _kept[key] = trainer, estimate_memory(trainer)  # traces the carry's shapes
        while len(_kept) > MAX_KEPT:
            _kept.popitem(last=False)
    trainer, memory = _kept[key]
    return dataclasses.replace(trainer, cfg=cfg), memory


def clear() -> None:
    """Forget every kept trainer (a test that counts the lowerings of one job starts with it)."""
    _kept.clear()
