"""When the host loop of a job acts: how many chunks it runs, and at which chunk boundaries it
evaluates and checkpoints.

The device schedule (:class:`gem_mjx.schedule.Schedule`) fixes a chunk's length; the host-only
fields of the config (``train.steps``, ``train.eval_every``, ``checkpoint.checkpoint_every``,
which no compiled program reads: gem_mjx/host/trainers.py) fix the rest. Pure, so that the
loop, a resume and the tests count alike.
"""

from __future__ import annotations

import dataclasses

from gem_mjx.config import Config
from gem_mjx.schedule import Schedule


@dataclasses.dataclass(frozen=True)
class Cadence:
    steps_per_chunk: int  # agent steps per seed per chunk
    chunks: int  # chunks of the whole job: train.steps rounded up to whole chunks
    eval_every: int  # 0: evaluate only on the last chunk
    checkpoint_every: int  # 0: checkpoint only on the last chunk and when stopped

    @classmethod
    def of(cls, cfg: Config, schedule: Schedule) -> Cadence:
        per_chunk = schedule.steps_per_chunk
        return cls(steps_per_chunk=per_chunk, chunks=max(1, -(-cfg.train.steps // per_chunk)),
                   eval_every=cfg.train.eval_every, checkpoint_every=cfg.checkpoint.checkpoint_every)

    @property
    def total_steps(self) -> int:
        """Agent steps per seed of the whole job."""
        return self.chunks * self.steps_per_chunk

    def chunk_at(self, step: int) -> int:
        """The index of the chunk that starts at agent step ``step``."""
        return step // self.steps_per_chunk

    def step_after(self, index: int) -> int:
        """The agent step at the end of chunk ``index``."""
        return (index + 1) * self.steps_per_chunk

    def is_last(self, index: int) -> bool:
        return index == self.chunks - 1

    def next_evaluation(self, step: int) -> int | None:
        """The step of the evaluation after one at ``step``: the next multiple of ``eval_every``
        (None with ``eval_every`` 0: none until the last chunk, which always evaluates)."""
        return None if self.eval_every == 0 else (step // self.eval_every + 1) * self.eval_every

    def resumed_next_evaluation(self, step: int, saved: int | None) -> int | None:
        """The next evaluation of a job resumed at ``step`` whose checkpoint saved ``saved``: a
        resume may change ``eval_every`` (a safe key), to or from 0."""
        if self.eval_every == 0:
            return None
        return self.next_evaluation(step) if saved is None else saved

    def evaluates(self, index: int, step: int, next_eval: int | None) -> bool:
        """Whether the boundary after chunk ``index`` (at ``step``) evaluates."""
        return (next_eval is not None and step >= next_eval) or self.is_last(index)

    def checkpoints(self, index: int, previous: int, step: int, stop_requested: bool) -> bool:
        """Whether the boundary after chunk ``index`` (from ``previous`` to ``step``) checkpoints:
        on the last chunk, on a stop request and each time ``step`` crosses a multiple of
        ``checkpoint_every``."""
        every = self.checkpoint_every
        return self.is_last(index) or stop_requested or (every > 0 and step // every > previous // every)
