"""The chunk loop of ``gem-mjx train``: :func:`train` runs a job, or continues one from a checkpoint.

The host only touches chunk boundaries: after each compiled chunk it notes seeds that went
non-finite, evaluates when due, warns of value estimates outside what the rewards allow
(:mod:`gem_mjx.host.value_range`), appends the log point to ``metrics.jsonl`` (flushed, so an
interrupted run keeps everything it logged: :mod:`gem_mjx.host.run_dir`), records an
evaluation episode with ``logging.record``, writes a checkpoint when due and updates the
progress bar. The first SIGINT/SIGTERM finishes the chunk and checkpoints; a second SIGINT
aborts. A job whose every seed is frozen stops at once, without a checkpoint (it would push an
intact one out), and says so (:attr:`TrainResult.all_frozen`). A resume falls back from a
damaged checkpoint to the newest intact one (:meth:`~gem_mjx.host.checkpoint.Checkpoints.restore_intact`).
Memory and disk are checked before anything is written (:mod:`gem_mjx.host.resources`).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import shutil
import signal
import sys
import time
from pathlib import Path

import jax
import numpy as np

from gem_mjx import config as config_lib
from gem_mjx.config import Config, ConfigError
from gem_mjx.host import checkpoint as checkpoint_lib
from gem_mjx.host import run_dir as run_dir_lib
from gem_mjx.host import trainers
from gem_mjx.host.cadence import Cadence
from gem_mjx.host.resources import check_disk, check_memory_fits, peak_memory
from gem_mjx.host.value_range import ValueWatch, is_kl_regularized, value_range
from gem_mjx.train import Trainer
from gem_mjx.types import TrainCarry


@dataclasses.dataclass
class TrainResult:
    run_dir: Path
    steps: int  # agent steps per seed done
    seconds: float
    eval_return: float | None  # mean over seeds of the last evaluation
    stopped: bool  # stopped early by a signal
    trainer: Trainer
    carry: TrainCarry
    frozen: dict  # seed index -> {"step", "cause"} of each seed that went non-finite
    out_of_range: list  # value estimates outside what the rewards allow (value_range.Excursion dicts)
    failed: bool = False  # stopped because a checkpoint could not be written
    all_frozen: bool = False  # stopped because every seed froze (the message says where and why)
    resumed_from: int | None = None  # the checkpoint step this session restored
    skipped: list = dataclasses.field(default_factory=list)  # (step, why) of damaged checkpoints set aside


def train(cfg: Config, echo=print, progress: bool | None = None, on_chunk=None, prepare_carry=None,
          resume: str | Path | None = None, resume_step: int | None = None, overwrite: bool = False) -> TrainResult:
    """Run the job of ``cfg``, or continue the one in ``resume`` (see
    :func:`gem_mjx.host.run_dir.resume_config`) from its latest checkpoint (or ``resume_step``).

    Args:
        echo: where one-line messages go.
        progress: override ``cfg.logging.progress``.
        on_chunk: optional ``f(chunk_index)`` called after each chunk is logged.
        prepare_carry: optional ``f(carry) -> carry`` applied once after init (the tests
            inject faults with it).
        overwrite: replace a non-empty run dir instead of refusing.
    """
    trainer, memory = _make_trainer(cfg, echo)
    if resume is not None:
        run_dir = Path(resume)
        candidates = _resume_candidates(trainer, run_dir, resume_step, memory, echo)
    else:
        check_disk(trainer, Path(cfg.logging.run_dir) if cfg.logging.run_dir else Path("runs"), echo, memory)
        run_dir, candidates = run_dir_lib.prepare_run_dir(cfg, overwrite), None
    job = _Job(cfg, trainer, run_dir, echo)
    try:
        if candidates is not None:
            job.restore(candidates)
        else:
            job.start(prepare_carry)
    except KeyboardInterrupt:  # before the stop flag's handler: say what the run dir holds
        echo(f"interrupted before training went on: {run_dir} is as it was" if candidates is not None
             else f"interrupted before training began: nothing was trained; {run_dir} holds its config and no checkpoint")
        raise
    except ConfigError:
        job.checkpoints.close()
        raise
    job.open_metrics()
    bar = _Progress(job.cadence.total_steps, cfg.logging.progress if progress is None else progress)
    try:
        with _StopFlag() as stop, bar:
            job.run_chunks(stop, bar, on_chunk)
            job.checkpoints.wait()
    except KeyboardInterrupt:
        job.abort()
        raise
    except checkpoint_lib.CheckpointError as err:
        echo(f"{err}; stopping")
        job.stopped = job.failed = True
    return job.finish()


def _make_trainer(cfg: Config, echo) -> tuple[Trainer, dict[str, int]]:
    """The validated job's trainer and its memory estimate, refused if it would not fit. The one
    place a training job's config is validated (each field was checked when it was built)."""
    config_lib.validate(cfg)
    if jax.devices()[0].platform == "cpu" and cfg.model.size != "tiny":
        echo(f"note: no GPU found; the {cfg.model.size} model on a CPU is slow. "
             "`gem-mjx train preset=cpu` trains a tiny model in minutes.")
    trainer, memory = trainers.trainer_for(cfg)  # an earlier job's of this process where the programs are the same
    check_memory_fits(trainer, echo, memory)
    return trainer, memory


def _resume_candidates(trainer: Trainer, run_dir: Path, resume_step: int | None, memory: dict, echo) -> list[int]:
    """The checkpoint steps ``run_dir`` may resume from, newest first: its latest (or
    ``resume_step``) and the older ones to fall back to, once the disk is checked; checkpoints
    after ``resume_step`` are moved aside (resuming abandons them)."""
    on_disk = checkpoint_lib.steps_on_disk(run_dir)
    if not on_disk:
        raise ConfigError(f"resume={run_dir}: it has no checkpoint; start it again with overwrite=true")
    start_step = on_disk[-1] if resume_step is None else resume_step
    if start_step not in on_disk:
        raise ConfigError(f"resume_step={start_step}: {run_dir} has checkpoints at steps {on_disk}")
    check_disk(trainer, run_dir, echo, memory)
    # Resuming from an older checkpoint abandons the newer ones: move them aside, not away.
    for later in (s for s in on_disk if s > start_step):
        aside = run_dir / "checkpoints-abandoned" / str(later)
        aside.parent.mkdir(exist_ok=True)
        shutil.move(str(checkpoint_lib.checkpoint_dir(run_dir) / str(later)), aside)
        echo(f"moved the later checkpoint {later} aside to {aside}")
    return [s for s in reversed(on_disk) if s <= start_step]


def short_episodes_note(steps: int, num_envs: int, episode_length: int, can_terminate: bool) -> str | None:
    """A note when no env of the job reaches the end of one episode: the steps are shared by
    the envs, so at many envs each env's replay holds only the start of its episodes (on
    cartpole-swingup, 64 envs learned more slowly than 16 at the same steps: PERFORMANCE.md)."""
    per_env = steps // num_envs
    if per_env >= episode_length:
        return None
    ends = "episodes end only where the task terminates" if can_terminate else "no training episode ends"
    return (f"note: each of the {num_envs} envs takes {per_env:,} of its {episode_length}-step episode's steps,"
            f" so {ends}; fewer envs (env.num_envs) give each env more steps")


class _Job:
    """One job in progress: its carry, the host state a checkpoint saves (step, evaluations
    done, next evaluation, wall time, frozen seeds) and what each chunk boundary does."""

    def __init__(self, cfg: Config, trainer: Trainer, run_dir: Path, echo):
        self.cfg, self.trainer, self.run_dir, self.echo = cfg, trainer, run_dir, echo
        self.checkpoints = checkpoint_lib.Checkpoints(run_dir, trainer, cfg.checkpoint.keep, cfg.checkpoint.save_replay)
        self.cadence = Cadence.of(cfg, trainer.schedule)
        total = self.cadence.total_steps
        if total != cfg.train.steps:
            echo(f"note: steps rounded up to {total} (whole chunks of {self.cadence.steps_per_chunk})")
        echo(f"run dir: {run_dir}  |  {cfg.train.algo} on {cfg.env.task}, {cfg.train.seeds} seed(s) x"
             f" {cfg.env.num_envs} envs, {total} steps per seed, seed phase {trainer.schedule.seed_steps} steps")
        note = short_episodes_note(total, cfg.env.num_envs, trainer.env.episode_length, trainer.env.can_terminate)
        if note:
            echo(note)
        self.frozen: dict[int, dict] = {}  # seed index -> {"step", "cause"}
        self.value_watch = ValueWatch(value_range(trainer.env.reward_range, trainer.discount, is_kl_regularized(cfg)))
        self.step, self.evaluations, self.wall_before = 0, 0, 0.0
        self.next_eval = self.cadence.next_evaluation(0)
        self.carry: TrainCarry | None = None
        self.resumed_from: int | None = None  # the checkpoint step this session restored
        self.skipped: list = []  # (step, why) of the damaged checkpoints set aside on the way
        self.all_frozen = False
        self.last_checkpoint: int | None = None
        self.last_eval: float | None = None  # mean over seeds of the last evaluation
        self.eval_returns = None  # the last chunk's evaluation returns, if it evaluated
        self.stopped = self.failed = False
        self.estimated = False  # the steady-state rate was reported
        self.recorder = None
        self.evaluator: concurrent.futures.Future | None = None  # (compiled evaluate, compile seconds)
        self.compiled_evaluate = None  # the evaluator's result, once the first evaluation waited for it

    def start(self, prepare_carry=None) -> None:
        self.carry = self.trainer.init(self.cfg.train.seed)
        if prepare_carry is not None:
            self.carry = prepare_carry(self.carry)

    def restore(self, candidates: list[int]) -> None:
        """The carry and host state of the newest intact checkpoint of ``candidates`` (damaged
        ones are moved aside on the way); metrics.jsonl cut back to it."""
        cfg, run_dir = self.cfg, self.run_dir
        start_step, self.carry, host, self.skipped = self.checkpoints.restore_intact(
            candidates, fresh_replay=lambda: self.trainer.init(cfg.train.seed).seeds.replay, echo=self.echo)
        self.step, self.evaluations = host["step"], host["evaluations"]
        self.next_eval = self.cadence.resumed_next_evaluation(self.step, host["next_eval"])
        self.resumed_from = start_step
        self.wall_before = host["wall_s"]
        self.frozen = {int(k): v for k, v in host["frozen"].items()}
        run_dir_lib.keep_metrics_until(run_dir, self.step)
        if "out_of_range" in host:
            self.value_watch = ValueWatch(self.value_watch.allowed, host["out_of_range"])
        else:  # a checkpoint from before the value-range check: scan the log it keeps
            self.value_watch.update(run_dir_lib.read_metrics(run_dir))
        config_lib.save(cfg, run_dir / "config.yaml")  # with the safe changes (steps, ...)
        self.echo(f"resuming from step {self.step} (checkpoint {self.checkpoints.root / str(self.step)})"
                  + "".join(f"; skipped checkpoint {s}: {why}" for s, why in self.skipped)
                  + ("" if host.get("save_replay") else "; its replay buffer was not saved: starting from an empty one"))
        self.last_checkpoint = self.step

    def open_metrics(self) -> None:
        """Open metrics.jsonl for appending and start this session's clock."""
        self.metrics = run_dir_lib.MetricsLog(self.run_dir)
        self.start_time = time.perf_counter()

    def wall(self) -> float:
        """Wall seconds of the whole job, earlier sessions included."""
        return self.wall_before + time.perf_counter() - self.start_time

    def run_chunks(self, stop: _StopFlag, bar: _Progress, on_chunk=None) -> None:
        """From the chunk of the current step to the last, or until stopped."""
        first_index, compiled = self.cadence.chunk_at(self.step), None
        if self.frozen and len(self.frozen) == self.cfg.train.seeds:  # resumed from a job whose seeds all froze
            self.stop_all_frozen()
            return
        for index in range(first_index, self.cadence.chunks):
            extra = None
            if compiled is None:  # the first chunk of this process: compile, then log its cost
                self.compile_evaluate_in_background()
                compile_start = time.perf_counter()
                compiled = self.trainer.chunk.lower(self.carry).compile()
                extra = {"compile_s": round(time.perf_counter() - compile_start, 3)}
            chunk_start = time.perf_counter()
            self.carry, summary = compiled(self.carry)
            summary = jax.device_get(summary)
            chunk_s = time.perf_counter() - chunk_start
            if extra is not None:
                extra.update(peak_memory(self.trainer))
            self.note_frozen(summary)
            previous, self.step = self.step, self.cadence.step_after(index)
            wall = self.evaluate_and_log(index, summary, extra)
            bar.update(self.step, wall, self.last_eval)
            self.report_rate_once(index, first_index, previous, chunk_s, wall)
            if on_chunk is not None:
                on_chunk(index)
            if len(self.frozen) == self.cfg.train.seeds:
                self.stop_all_frozen()
                break
            if not self.checkpoint_if_due(index, previous, stop):
                break
            if stop.requested:
                self.stopped = True
                break

    def compile_evaluate_in_background(self) -> None:
        """Compile the evaluation program in a thread (XLA releases the GIL), so that it
        overlaps the chunk's compile and the first chunks instead of delaying the first
        evaluation (88 s on an H200 for the 5M h1hand job)."""
        shapes = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), self.carry)

        def compile_evaluate():
            start = time.perf_counter()
            return self.trainer.compile_evaluate(shapes), time.perf_counter() - start

        pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="compile-evaluate")
        self.evaluator = pool.submit(compile_evaluate)
        pool.shutdown(wait=False)

    def note_frozen(self, summary) -> None:
        cfg = self.cfg
        for seed in map(int, np.flatnonzero(summary["health/frozen"])):
            if seed not in self.frozen:
                cause = self.trainer.health_causes()[int(summary["health/cause"][seed])]
                step = int(summary["health/step"][seed])
                self.frozen[seed] = {"step": step, "cause": cause}
                if step == self.resumed_from:  # its first step from the checkpoint: not this training's doing
                    self.frozen[seed]["restored"] = True
                    what = (f"at step {step}, the step its checkpoint {self.checkpoints.root / str(step)} was restored"
                            f" from: {cause} went non-finite at once, so that checkpoint holds a damaged or already"
                            " diverged state")
                else:
                    what = f"at step {step}: {cause} went non-finite"
                self.echo(f"seed {cfg.train.seed + seed} froze {what}; {cfg.train.seeds - len(self.frozen)} other"
                          " seed(s) continue")

    def stop_all_frozen(self) -> None:
        """Every seed is frozen: stop now, without a checkpoint (it would push out an intact one)."""
        self.all_frozen = self.stopped = True
        first = min(self.frozen.values(), key=lambda f: f["step"])
        restored = all(f.get("restored") for f in self.frozen.values())
        self.stop_cause = (f"every seed is frozen (the first at step {first['step']}: {first['cause']} went non-finite"
                           + (f"; all at the step restored from checkpoint {self.resumed_from}: a damaged or diverged"
                              " checkpoint" if restored else "") + ")")
        self.echo(f"stopping {self.run_dir} at step {self.step}: {self.stop_cause}; no checkpoint written, the last"
                  f" is {'none' if self.last_checkpoint is None else f'step {self.last_checkpoint}'}")

    def evaluate_and_log(self, index: int, summary, extra: dict | None) -> float:
        """Evaluate if due (and on the last chunk), append the log point, record the
        evaluation with ``logging.record``; the job's wall time at the log point."""
        cfg = self.cfg
        self.eval_returns = None
        if self.cadence.evaluates(index, self.step, self.next_eval):
            self.evaluations += 1
            if self.compiled_evaluate is None:  # the first evaluation of this process
                wait_start = time.perf_counter()
                self.compiled_evaluate, compile_s = self.evaluator.result()  # re-raises the compile's error
                extra = {**(extra or {}), "eval_compile_s": round(compile_s, 3),
                         "eval_compile_wait_s": round(time.perf_counter() - wait_start, 3)}
            self.eval_returns = np.asarray(jax.device_get(self.compiled_evaluate(self.carry, self.evaluations - 1)))
            self.last_eval = float(np.mean(self.eval_returns))
            self.next_eval = self.cadence.next_evaluation(self.step)
        wall = self.wall()
        records = run_dir_lib.seed_records(cfg, self.step, wall, summary, self.eval_returns, self.frozen, extra)
        self.metrics.append(records)
        for excursion in self.value_watch.update(records):
            self.echo(self.value_watch.warning(excursion))
        if self.eval_returns is not None and cfg.logging.record:
            self.record_evaluation()
        return wall

    def record_evaluation(self) -> None:
        """record=true: one evaluation episode of the first seed, with the curves so far."""
        from gem_mjx.host import recording

        cfg, step = self.cfg, self.step
        self.recorder = self.recorder or recording.make_recorder(self.trainer, 1)
        rollout = recording.record_rollout(self.trainer, self.carry, 0, 1,
                                           jax.random.PRNGKey(cfg.train.seed + 30_000 + step),
                                           f"seed {cfg.train.seed} at step {step}", self.recorder)
        recording.write(rollout, self.run_dir / "recordings" / f"eval_step{step:09d}.rrd",
                        run_dir_lib.read_metrics(self.run_dir), self.echo, self.trainer.env.mj_model)

    def report_rate_once(self, index: int, first_index: int, previous: int, chunk_s: float, wall: float) -> None:
        """The steady-state rate and total time, once: from a chunk of learning steps only (not
        the first (warm-up), not the seed phase (no updates) nor the one that ends it
        (pretraining), not the last); evaluations are left out."""
        if (self.estimated or index <= first_index or previous < self.trainer.schedule.seed_steps
                or index >= self.cadence.chunks - 1):
            return
        self.estimated = True
        self.echo(f"steady state (steps {previous}-{self.step}, after the seed phase): "
                  f"{self.cadence.steps_per_chunk / chunk_s:,.0f} steps/s per seed; estimated total"
                  f" {(wall + chunk_s * (self.cadence.chunks - index - 1)) / 3600:.2f} h (evaluations add to it)")

    def checkpoint_if_due(self, index: int, previous: int, stop: _StopFlag) -> bool:
        """Checkpoint on the last chunk, on a stop request and every ``checkpoint_every`` steps;
        False (the job stops, failed) if the write failed."""
        if not self.cadence.checkpoints(index, previous, self.step, stop.requested):
            return True
        try:
            host = {"step": self.step, "evaluations": self.evaluations, "next_eval": self.next_eval,
                    "wall_s": self.wall(), "frozen": self.frozen, "out_of_range": self.value_watch.as_list()}
            self.checkpoints.save(self.step, self.carry, host)
            self.last_checkpoint = self.step
        except checkpoint_lib.CheckpointError as err:
            last = self.last_checkpoint
            self.echo(f"{err}; the previous checkpoint ({'none' if last is None else f'step {last}'}) is kept;"
                      " stopping" + (f": resume with gem-mjx train resume={self.run_dir}" if last else ""))
            self.stopped = self.failed = True
            return False
        return True

    def abort(self) -> None:
        """A second Ctrl-C: close the metrics and name the checkpoint to resume from."""
        self.metrics.close()
        on_disk = checkpoint_lib.steps_on_disk(self.run_dir)
        self.echo("aborted; the last complete checkpoint is "
                  + (f"step {on_disk[-1]}: gem-mjx train resume={self.run_dir}" if on_disk else "none"))

    def finish(self) -> TrainResult:
        """Close the checkpoints and metrics, write summary.json, say how it ended."""
        cfg, echo = self.cfg, self.echo
        self.checkpoints.close()
        self.metrics.close()
        seconds = time.perf_counter() - self.start_time
        final = None if self.eval_returns is None else [run_dir_lib.json_float(x) for x in self.eval_returns]
        out_of_range = self.value_watch.as_list()
        run_dir_lib.write_summary(self.run_dir, cfg, self.step, seconds, self.stopped, final, self.frozen,
                                  self.value_watch.allowed, out_of_range,
                                  stop_cause=self.stop_cause if self.all_frozen else None)
        if self.stopped and not self.failed and not self.all_frozen:
            echo(f"stopped after {self.step} steps, checkpoint written; resume with: gem-mjx train resume={self.run_dir}")
        echo((f"failed: {self.run_dir} stopped at step {self.step}: {self.stop_cause}" if self.all_frozen else
              f"done: {self.step} steps per seed in {seconds:.0f} s") + "; last eval return "
             + ("-" if self.last_eval is None else f"{self.last_eval:.1f}")
             + ("" if not self.frozen else f"; frozen seeds: {sorted(cfg.train.seed + s for s in self.frozen)}")
             + ("" if not out_of_range else
                f"; value estimates outside {self.value_watch.allowed.describe()}:"
                f" seeds {sorted({e['seed'] for e in out_of_range})} (summary.json)"))
        return TrainResult(run_dir=self.run_dir, steps=self.step, seconds=seconds, eval_return=self.last_eval,
                           stopped=self.stopped, trainer=self.trainer, carry=self.carry, frozen=self.frozen,
                           out_of_range=out_of_range, failed=self.failed, all_frozen=self.all_frozen,
                           resumed_from=self.resumed_from, skipped=self.skipped)


class _StopFlag:
    """First SIGINT/SIGTERM: finish the current chunk, then stop. Second SIGINT: abort."""

    def __init__(self):
        self.requested = False

    def __enter__(self):
        self._previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        signal.signal(signal.SIGINT, self._handle)
        signal.signal(signal.SIGTERM, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested and signum == signal.SIGINT:
            signal.signal(signal.SIGINT, signal.default_int_handler)
            raise KeyboardInterrupt
        self.requested = True
        print("stop requested: finishing this chunk, then a checkpoint (Ctrl-C again aborts)", file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        return False


class _Progress:
    """A rich progress bar: env steps, steps/s, last eval return, ETA (or nothing)."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled

    def __enter__(self):
        if self.enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self._progress = Progress(
                TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"), BarColumn(),
                TextColumn("{task.fields[rate]} steps/s"), TextColumn("eval {task.fields[eval]}"),
                TimeRemainingColumn(),
            )
            self._progress.__enter__()
            self._task = self._progress.add_task("train", total=self.total, rate="-", eval="-")
        return self

    def update(self, step: int, wall: float, last_eval):
        if self.enabled:
            self._progress.update(self._task, completed=step, rate=f"{step / max(wall, 1e-9):,.0f}",
                                  eval="-" if last_eval is None else f"{last_eval:.1f}")

    def __exit__(self, *exc):
        if self.enabled:
            self._progress.__exit__(*exc)
        return False
