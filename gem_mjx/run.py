"""Host side of a training job: run dir, chunk loop, evaluation, metrics, progress, Ctrl-C.

The host only touches chunk boundaries. ``metrics.jsonl`` gets one JSON object per seed per
log point (``step``, ``seed``, ``wall_s`` and metric keys) and is flushed every chunk, so an
interrupted run keeps everything it logged.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import time
from pathlib import Path

import jax
import numpy as np

from gem_mjx import config as config_lib
from gem_mjx import replay as replay_lib
from gem_mjx.config import Config, ConfigError
from gem_mjx.train import Trainer, make_env, make_train
from gem_mjx.types import TrainCarry


def default_run_dir(cfg: Config) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{cfg.train.algo}-{cfg.env.task}-{stamp}"


def prepare_run_dir(cfg: Config) -> Path:
    """Create the run dir and write ``config.yaml``; refuse to reuse a non-empty one."""
    run_dir = Path(cfg.logging.run_dir) if cfg.logging.run_dir else default_run_dir(cfg)
    if run_dir.exists() and any(run_dir.iterdir()):
        raise ConfigError(f"run dir {run_dir} already exists and is not empty; choose another run_dir")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"cannot create run dir {run_dir}: {err.strerror}") from None
    config_lib.save(cfg, run_dir / "config.yaml")
    return run_dir


def device_memory_bytes() -> tuple[str, int | None]:
    device = jax.devices()[0]
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if stats and "bytes_limit" in stats:
        return device.platform, int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    try:
        import psutil

        return device.platform, int(psutil.virtual_memory().available)
    except ImportError:
        return device.platform, None


def check_replay_fits(cfg: Config, obs_dim: int, action_dim: int, echo=print) -> int:
    per_seed = replay_lib.replay_bytes(cfg.replay.capacity, cfg.env.num_envs, obs_dim, action_dim)
    total = per_seed * cfg.train.seeds
    platform, free = device_memory_bytes()
    echo(f"replay: {per_seed / 2**30:.2f} GiB per seed x {cfg.train.seeds} seeds = {total / 2**30:.2f} GiB"
         f" on {platform} ({'unknown' if free is None else f'{free / 2**30:.1f} GiB'} free)")
    if free is not None and total > 0.8 * free:
        raise ConfigError(
            f"replay of {total / 2**30:.2f} GiB does not fit in the {free / 2**30:.1f} GiB free on {platform};"
            " lower replay.capacity, train.seeds or env.num_envs"
        )
    return total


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

    def __exit__(self, *exc):
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        return False


def _scalar(value):
    value = float(value)
    return value if math.isfinite(value) else None


@dataclasses.dataclass
class TrainResult:
    run_dir: Path
    steps: int  # agent steps per seed done
    seconds: float
    eval_return: float | None  # mean over seeds of the last evaluation
    stopped: bool  # stopped early by a signal
    trainer: Trainer
    carry: TrainCarry


def train(cfg: Config, echo=print, progress: bool | None = None, on_chunk=None) -> TrainResult:
    """Run the job of ``cfg``.

    Args:
        echo: where one-line messages go.
        progress: override ``cfg.logging.progress``.
        on_chunk: optional ``f(chunk_index)`` called after each chunk is logged.
    """
    config_lib.validate(cfg)
    env = make_env(cfg)
    if jax.devices()[0].platform == "cpu" and cfg.model.size != "tiny":
        echo(f"note: no GPU found; the {cfg.model.size} model on a CPU is slow. "
             "`gem-mjx train preset=cpu` trains a tiny model in minutes.")
    check_replay_fits(cfg, env.observation_size, env.action_size, echo)
    run_dir = prepare_run_dir(cfg)
    trainer = make_train(cfg, env)
    num_envs, steps_per_chunk = cfg.env.num_envs, trainer.steps_per_chunk
    chunks = max(1, -(-cfg.train.steps // steps_per_chunk))
    if chunks * steps_per_chunk != cfg.train.steps:
        echo(f"note: steps rounded up to {chunks * steps_per_chunk} (whole chunks of {steps_per_chunk})")
    echo(f"run dir: {run_dir}  |  {cfg.train.algo} on {cfg.env.task}, {cfg.train.seeds} seed(s) x {num_envs} envs,"
         f" {chunks * steps_per_chunk} steps per seed, seed phase {trainer.seed_steps} steps")
    show_progress = cfg.logging.progress if progress is None else progress
    carry = trainer.init(cfg.train.seed)
    eval_key = jax.random.PRNGKey(cfg.train.seed + 10_000)
    metrics_file = (run_dir / "metrics.jsonl").open("a")
    start = time.perf_counter()
    last_eval, next_eval, stopped = None, cfg.train.eval_every, False
    bar = _Progress(chunks * steps_per_chunk, show_progress)
    def evaluate():
        nonlocal eval_key
        eval_key, key = jax.random.split(eval_key)
        return np.asarray(jax.device_get(trainer.evaluate(carry, key)))

    def write(step, summary, eval_returns):
        wall = time.perf_counter() - start
        for seed in range(cfg.train.seeds):
            record = {"step": step, "seed": cfg.train.seed + seed, "wall_s": round(wall, 3)}
            for name, values in (summary or {}).items():
                record[name] = _scalar(values[seed])
            if summary is not None and summary["train/episodes"][seed] == 0:
                record["train/return"] = None
            if eval_returns is not None:
                record["eval/return"] = _scalar(eval_returns[seed])
            metrics_file.write(json.dumps(record) + "\n")
        metrics_file.flush()
        return wall

    step = 0
    with _StopFlag() as stop, bar:
        for index in range(chunks):
            carry, summary = trainer.chunk(carry)
            summary = jax.device_get(summary)
            step = (index + 1) * steps_per_chunk
            eval_returns = None
            if step >= next_eval or index == chunks - 1 or stop.requested:
                eval_returns = evaluate()
                last_eval = float(np.mean(eval_returns))
                while next_eval <= step:
                    next_eval += cfg.train.eval_every
            wall = write(step, summary, eval_returns)
            bar.update(step, wall, last_eval)
            if index == 0:
                first_chunk_done = time.perf_counter()
            elif index == 1 and chunks > 2:
                # The first chunk includes compilation: estimate from the second one.
                per_chunk = time.perf_counter() - first_chunk_done
                echo(f"steady state: {steps_per_chunk / per_chunk:,.0f} steps/s per seed; estimated total"
                     f" {(wall + per_chunk * (chunks - 2)) / 3600:.2f} h (evaluations add to it)")
            if on_chunk is not None:
                on_chunk(index)
            if stop.requested:
                stopped = True
                if eval_returns is None:  # the stop came after this chunk was logged
                    eval_returns = evaluate()
                    last_eval = float(np.mean(eval_returns))
                    write(step, None, eval_returns)
                break
    metrics_file.close()
    seconds = time.perf_counter() - start
    if stopped:
        echo(f"stopped after {step} steps; metrics kept in {run_dir / 'metrics.jsonl'}")
    echo(f"done: {step} steps per seed in {seconds:.0f} s; last eval return "
         + ("-" if last_eval is None else f"{last_eval:.1f}"))
    return TrainResult(run_dir=run_dir, steps=step, seconds=seconds, eval_return=last_eval, stopped=stopped,
                       trainer=trainer, carry=carry)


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
