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

from gem_mjx import agent as agent_lib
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
    samples = p.num_samples * agent_lib.num_branches(cfg) * (p.horizon + 1) * width * 4
    update = 3 * cfg.replay.batch_size * (p.horizon + 1) * (env.observation_size + 4 * width) * 4
    return {
        "replay": replay_lib.replay_bytes(cfg.replay.capacity, cfg.env.num_envs, env.observation_size, env.action_size),
        "networks + optimizer": nbytes(shapes.agent),
        "envs + warm starts": nbytes((shapes.env_state, shapes.plan_mean)),
        "workspace (approx.)": max(samples * max(cfg.env.num_envs, cfg.train.eval_episodes), update),
    }


def check_memory_fits(trainer: Trainer, echo=print) -> int:
    """Refuse a sweep whose estimated memory per device exceeds 90% of what is free there."""
    cfg = trainer.cfg
    parts = estimate_memory(trainer)
    per_seed = sum(parts.values())
    devices = trainer.mesh.devices.size
    per_device = per_seed * cfg.train.seeds // devices
    platform, free = device_memory_bytes()
    gib = lambda b: f"{b / 2**30:.2f} GiB"  # noqa: E731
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
    frozen: dict  # seed index -> {"step", "cause"} of each seed that went non-finite


def train(cfg: Config, echo=print, progress: bool | None = None, on_chunk=None, prepare_carry=None) -> TrainResult:
    """Run the job of ``cfg``.

    Args:
        echo: where one-line messages go.
        progress: override ``cfg.logging.progress``.
        on_chunk: optional ``f(chunk_index)`` called after each chunk is logged.
        prepare_carry: optional ``f(carry) -> carry`` applied once after init (the tests
            inject faults with it).
    """
    config_lib.validate(cfg)
    env = make_env(cfg)
    if jax.devices()[0].platform == "cpu" and cfg.model.size != "tiny":
        echo(f"note: no GPU found; the {cfg.model.size} model on a CPU is slow. "
             "`gem-mjx train preset=cpu` trains a tiny model in minutes.")
    trainer = make_train(cfg, env)
    check_memory_fits(trainer, echo)
    run_dir = prepare_run_dir(cfg)
    num_envs, steps_per_chunk = cfg.env.num_envs, trainer.steps_per_chunk
    chunks = max(1, -(-cfg.train.steps // steps_per_chunk))
    if chunks * steps_per_chunk != cfg.train.steps:
        echo(f"note: steps rounded up to {chunks * steps_per_chunk} (whole chunks of {steps_per_chunk})")
    echo(f"run dir: {run_dir}  |  {cfg.train.algo} on {cfg.env.task}, {cfg.train.seeds} seed(s) x {num_envs} envs,"
         f" {chunks * steps_per_chunk} steps per seed, seed phase {trainer.seed_steps} steps")
    show_progress = cfg.logging.progress if progress is None else progress
    carry = trainer.init(cfg.train.seed)
    if prepare_carry is not None:
        carry = prepare_carry(carry)
    evaluations = 0
    frozen: dict[int, dict] = {}  # seed index -> {"step", "cause"}
    metrics_file = (run_dir / "metrics.jsonl").open("a")
    start = time.perf_counter()
    last_eval, next_eval, stopped = None, cfg.train.eval_every, False
    bar = _Progress(chunks * steps_per_chunk, show_progress)
    def evaluate():
        nonlocal evaluations
        evaluations += 1
        return np.asarray(jax.device_get(trainer.evaluate(carry, evaluations - 1)))

    recorder = None

    def record_evaluation(step):
        """record=true: one evaluation episode of the first seed, with the curves so far."""
        nonlocal recorder
        from gem_mjx import record as record_lib
        from gem_mjx import rollout as rollout_lib
        from viz.rerun_log import read_metrics

        recorder = recorder or rollout_lib.make_recorder(trainer, 1)
        rollout = rollout_lib.record_rollout(trainer, carry, 0, 1, jax.random.PRNGKey(cfg.train.seed + 30_000 + step),
                                             f"seed {cfg.train.seed} at step {step}", recorder)
        record_lib.write(rollout, run_dir / "recordings" / f"eval_step{step:09d}.rrd", read_metrics(run_dir), echo,
                         trainer.env.mj_model)

    def note_frozen(summary):
        for seed in map(int, np.flatnonzero(summary["health/frozen"])):
            if seed not in frozen:
                cause = trainer.health_causes[int(summary["health/cause"][seed])]
                frozen[seed] = {"step": int(summary["health/step"][seed]), "cause": cause}
                echo(f"seed {cfg.train.seed + seed} froze at step {frozen[seed]['step']}: {cause} went non-finite;"
                     f" {cfg.train.seeds - len(frozen)} other seed(s) continue")

    def write(step, summary, eval_returns):
        wall = time.perf_counter() - start
        for seed in range(cfg.train.seeds):
            record = {"step": step, "seed": cfg.train.seed + seed, "wall_s": round(wall, 3)}
            for name, values in (summary or {}).items():
                if not name.startswith("health/"):
                    # a frozen seed's training metrics are those of its rejected updates: not logged
                    record[name] = None if seed in frozen else _scalar(values[seed])
            if summary is not None and summary["train/episodes"][seed] == 0:
                record["train/return"] = None
            if seed in frozen:
                record.update({"frozen": True, "frozen_step": frozen[seed]["step"], "frozen_cause": frozen[seed]["cause"]})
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
            note_frozen(summary)
            step = (index + 1) * steps_per_chunk
            eval_returns = None
            if step >= next_eval or index == chunks - 1 or stop.requested:
                eval_returns = evaluate()
                last_eval = float(np.mean(eval_returns))
                while next_eval <= step:
                    next_eval += cfg.train.eval_every
            wall = write(step, summary, eval_returns)
            if eval_returns is not None and cfg.logging.record:
                record_evaluation(step)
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
    final = None if eval_returns is None else [_scalar(x) for x in eval_returns]
    write_summary(run_dir, cfg, step, seconds, stopped, final, frozen)
    if stopped:
        echo(f"stopped after {step} steps; metrics kept in {run_dir / 'metrics.jsonl'}")
    echo(f"done: {step} steps per seed in {seconds:.0f} s; last eval return "
         + ("-" if last_eval is None else f"{last_eval:.1f}")
         + ("" if not frozen else f"; frozen seeds: {sorted(cfg.train.seed + s for s in frozen)}"))
    return TrainResult(run_dir=run_dir, steps=step, seconds=seconds, eval_return=last_eval, stopped=stopped,
                       trainer=trainer, carry=carry, frozen=frozen)


def write_summary(run_dir: Path, cfg: Config, step: int, seconds: float, stopped: bool, final, frozen) -> None:
    """``summary.json``: per seed its last evaluation return and whether (and why) it froze."""
    seeds = [{"seed": cfg.train.seed + i, "final_eval_return": None if final is None else final[i],
              "frozen": i in frozen, **({"frozen_step": frozen[i]["step"], "frozen_cause": frozen[i]["cause"]}
                                        if i in frozen else {})} for i in range(cfg.train.seeds)]
    summary = {"algo": cfg.train.algo, "task": cfg.env.task, "steps": step, "seconds": round(seconds, 1),
               "stopped": stopped, "seeds": seeds}
    tmp = run_dir / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1) + "\n")
    tmp.replace(run_dir / "summary.json")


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
