"""Host side of a training job: run dir, chunk loop, evaluation, metrics, progress, Ctrl-C.

The host only touches chunk boundaries. ``metrics.jsonl`` gets one JSON object per seed per
log point (``step``, ``seed``, ``wall_s`` and metric keys) and is flushed every chunk, so an
interrupted run keeps everything it logged.
"""

from __future__ import annotations

import dataclasses
import json
import math
import resource
import shutil
import signal
import sys
import time
from pathlib import Path

import jax
import numpy as np

from gem_mjx import agent as agent_lib
from gem_mjx import checkpoint as checkpoint_lib
from gem_mjx import config as config_lib
from gem_mjx import replay as replay_lib
from gem_mjx.config import Config, ConfigError
from gem_mjx.train import Trainer, make_env, make_train
from gem_mjx.types import TrainCarry


def default_run_dir(cfg: Config) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{cfg.train.algo}-{cfg.env.task}-{stamp}"


def prepare_run_dir(cfg: Config, overwrite: bool = False) -> Path:
    """Create the run dir and write ``config.yaml``; refuse to reuse a non-empty one unless
    ``overwrite`` (then its old contents are deleted)."""
    run_dir = Path(cfg.logging.run_dir) if cfg.logging.run_dir else default_run_dir(cfg)
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"cannot create run dir {run_dir}: a file of that name exists")
    if run_dir.exists() and any(run_dir.iterdir()):
        if not overwrite:
            raise ConfigError(f"run dir {run_dir} already exists and is not empty; continue it with"
                              f" resume={run_dir}, replace it with overwrite=true, or choose another run_dir")
        shutil.rmtree(run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        config_lib.save(cfg, run_dir / "config.yaml")
    except OSError as err:
        raise ConfigError(f"cannot create run dir {run_dir}: {err.strerror or err}") from None
    return run_dir


# Config keys a resume may change: they do not touch the saved state or the computation.
SAFE_RESUME_KEYS = ("train.steps", "train.eval_every", "logging.progress", "logging.record", "logging.run_dir",
                    "checkpoint.checkpoint_every", "checkpoint.keep")


def resume_config(run_dir: str | Path, overrides: list[str]) -> Config:
    """The saved config of ``run_dir`` with ``overrides``; refuse changes outside
    :data:`SAFE_RESUME_KEYS`, naming every differing key."""
    run_dir = Path(run_dir)
    saved_path = run_dir / "config.yaml"
    if not saved_path.is_file():
        raise ConfigError(f"resume={run_dir}: no config.yaml there (not a run dir)")
    saved = config_lib.load_file(saved_path)
    cfg = config_lib.load([f"config={saved_path}", *overrides, f"run_dir={run_dir}"])
    flat = lambda c: {f"{s}.{k}": v for s, fields in config_lib.to_dict(c).items() if isinstance(fields, dict)  # noqa: E731
                      for k, v in fields.items()}
    before, after = flat(saved), flat(cfg)
    unsafe = sorted(k for k in after if before.get(k) != after[k] and k not in SAFE_RESUME_KEYS)
    if unsafe:
        raise ConfigError(f"resume={run_dir}: {', '.join(unsafe)} differ from its config.yaml; only"
                          f" {', '.join(SAFE_RESUME_KEYS)} are safe to change on resume")
    return cfg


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


def format_bytes(n: float) -> str:
    """``n`` bytes in the largest binary unit it fills (GiB, MiB, KiB), two decimals."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.2f} {unit}"
    return f"{int(n)} B"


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
    failed: bool = False  # stopped because a checkpoint could not be written


def train(cfg: Config, echo=print, progress: bool | None = None, on_chunk=None, prepare_carry=None,
          resume: str | Path | None = None, resume_step: int | None = None, overwrite: bool = False) -> TrainResult:
    """Run the job of ``cfg``, or continue the one in ``resume`` (see :func:`resume_config`)
    from its latest checkpoint (or ``resume_step``).

    Args:
        echo: where one-line messages go.
        progress: override ``cfg.logging.progress``.
        on_chunk: optional ``f(chunk_index)`` called after each chunk is logged.
        prepare_carry: optional ``f(carry) -> carry`` applied once after init (the tests
            inject faults with it).
        overwrite: replace a non-empty run dir instead of refusing.
    """
    config_lib.validate(cfg)
    env = make_env(cfg)
    if jax.devices()[0].platform == "cpu" and cfg.model.size != "tiny":
        echo(f"note: no GPU found; the {cfg.model.size} model on a CPU is slow. "
             "`gem-mjx train preset=cpu` trains a tiny model in minutes.")
    trainer = make_train(cfg, env)
    memory = estimate_memory(trainer)  # traces the carry's shapes: once, for both checks
    check_memory_fits(trainer, echo, memory)
    if resume is not None:
        run_dir = Path(resume)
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
    else:
        check_disk(trainer, Path(cfg.logging.run_dir) if cfg.logging.run_dir else Path("runs"), echo, memory)
        run_dir = prepare_run_dir(cfg, overwrite)
    checkpoints = checkpoint_lib.Checkpoints(run_dir, trainer, cfg.checkpoint.keep, cfg.checkpoint.save_replay)
    num_envs, steps_per_chunk = cfg.env.num_envs, trainer.steps_per_chunk
    chunks = max(1, -(-cfg.train.steps // steps_per_chunk))
    if chunks * steps_per_chunk != cfg.train.steps:
        echo(f"note: steps rounded up to {chunks * steps_per_chunk} (whole chunks of {steps_per_chunk})")
    echo(f"run dir: {run_dir}  |  {cfg.train.algo} on {cfg.env.task}, {cfg.train.seeds} seed(s) x {num_envs} envs,"
         f" {chunks * steps_per_chunk} steps per seed, seed phase {trainer.seed_steps} steps")
    show_progress = cfg.logging.progress if progress is None else progress
    frozen: dict[int, dict] = {}  # seed index -> {"step", "cause"}
    evaluations, next_eval, wall_before, step = 0, cfg.train.eval_every, 0.0, 0
    if resume is not None:
        carry, host = checkpoints.restore(start_step, fresh_replay=lambda: trainer.init(cfg.train.seed).seeds.replay)
        step, evaluations, next_eval, wall_before = host["step"], host["evaluations"], host["next_eval"], host["wall_s"]
        frozen = {int(k): v for k, v in host["frozen"].items()}
        _keep_metrics_until(run_dir, step)
        config_lib.save(cfg, run_dir / "config.yaml")  # with the safe changes (steps, ...)
        echo(f"resuming from step {step} (checkpoint {checkpoints.root / str(step)})"
             + ("" if host.get("save_replay") else "; its replay buffer was not saved: starting from an empty one"))
    else:
        carry = trainer.init(cfg.train.seed)
        if prepare_carry is not None:
            carry = prepare_carry(carry)
    metrics_file = (run_dir / "metrics.jsonl").open("a")
    start = time.perf_counter()
    last_eval, stopped, failed = None, False, False
    last_checkpoint = step if resume is not None else None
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

    def write(step, summary, eval_returns, extra=None):
        wall = wall_before + time.perf_counter() - start
        for seed in range(cfg.train.seeds):
            record = {"step": step, "seed": cfg.train.seed + seed, "wall_s": round(wall, 3), **(extra or {})}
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

    def save_checkpoint(step):
        nonlocal last_checkpoint
        host = {"step": step, "evaluations": evaluations, "next_eval": next_eval,
                "wall_s": wall_before + time.perf_counter() - start, "frozen": frozen}
        checkpoints.save(step, carry, host)
        last_checkpoint = step

    every = cfg.checkpoint.checkpoint_every
    first_index = step // steps_per_chunk
    compiled = None
    eval_returns = None
    estimated = False
    try:
        with _StopFlag() as stop, bar:
            for index in range(first_index, chunks):
                extra = None
                if compiled is None:  # the first chunk of this process: compile, then log its cost
                    compile_start = time.perf_counter()
                    compiled = trainer.chunk.lower(carry).compile()
                    extra = {"compile_s": round(time.perf_counter() - compile_start, 3)}
                chunk_start = time.perf_counter()
                carry, summary = compiled(carry)
                summary = jax.device_get(summary)
                chunk_s = time.perf_counter() - chunk_start
                if extra is not None:
                    extra.update(peak_memory(trainer))
                note_frozen(summary)
                previous, step = step, (index + 1) * steps_per_chunk
                eval_returns = None
                if step >= next_eval or index == chunks - 1:
                    eval_returns = evaluate()
                    last_eval = float(np.mean(eval_returns))
                    while next_eval <= step:
                        next_eval += cfg.train.eval_every
                wall = write(step, summary, eval_returns, extra)
                if eval_returns is not None and cfg.logging.record:
                    record_evaluation(step)
                bar.update(step, wall, last_eval)
                if not estimated and index > first_index and previous >= trainer.seed_steps and index < chunks - 1:
                    # A chunk of learning steps only: not the first (warm-up), not the seed phase (no
                    # updates) nor the one that ends it (pretraining); evaluations are left out.
                    estimated = True
                    echo(f"steady state (steps {previous}-{step}, after the seed phase): "
                         f"{steps_per_chunk / chunk_s:,.0f} steps/s per seed; estimated total"
                         f" {(wall + chunk_s * (chunks - index - 1)) / 3600:.2f} h (evaluations add to it)")
                if on_chunk is not None:
                    on_chunk(index)
                due = index == chunks - 1 or stop.requested or (every > 0 and step // every > previous // every)
                if due:
                    try:
                        save_checkpoint(step)
                    except checkpoint_lib.CheckpointError as err:
                        echo(f"{err}; the previous checkpoint ({'none' if last_checkpoint is None else f'step {last_checkpoint}'})"
                             f" is kept; stopping" + (f": resume with gem-mjx train resume={run_dir}" if last_checkpoint else ""))
                        stopped = failed = True
                        break
                if stop.requested:
                    stopped = True
                    break
            checkpoints.wait()
    except KeyboardInterrupt:
        metrics_file.close()
        echo(f"aborted; the last complete checkpoint is "
             + (f"step {checkpoint_lib.steps_on_disk(run_dir)[-1]}: gem-mjx train resume={run_dir}"
                if checkpoint_lib.steps_on_disk(run_dir) else "none"))
        raise
    except checkpoint_lib.CheckpointError as err:
        echo(f"{err}; stopping")
        stopped = failed = True
    checkpoints.close()
    metrics_file.close()
    seconds = time.perf_counter() - start
    final = None if eval_returns is None else [_scalar(x) for x in eval_returns]
    write_summary(run_dir, cfg, step, seconds, stopped, final, frozen)
    if stopped and not failed:
        echo(f"stopped after {step} steps, checkpoint written; resume with: gem-mjx train resume={run_dir}")
    echo(f"done: {step} steps per seed in {seconds:.0f} s; last eval return "
         + ("-" if last_eval is None else f"{last_eval:.1f}")
         + ("" if not frozen else f"; frozen seeds: {sorted(cfg.train.seed + s for s in frozen)}"))
    return TrainResult(run_dir=run_dir, steps=step, seconds=seconds, eval_return=last_eval, stopped=stopped,
                       trainer=trainer, carry=carry, frozen=frozen, failed=failed)


def peak_memory(trainer: Trainer) -> dict:
    """Peak memory after the first chunk: the device's where it reports one (GPU), else the
    host process's peak resident set (CPU, where device memory is host memory)."""
    stats = [d.memory_stats() or {} for d in trainer.mesh.devices.flat]
    peaks = [s.get("peak_bytes_in_use") for s in stats]
    if all(p is not None for p in peaks):
        return {"peak_memory_bytes": int(max(peaks)), "peak_memory_of": "device"}
    return {"peak_memory_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
            "peak_memory_of": "host process"}


def _keep_metrics_until(run_dir: Path, step: int) -> None:
    """Before resuming at ``step``: metrics.jsonl keeps the records up to ``step`` (those after
    it will be logged again); the whole previous file is kept beside it."""
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= step:
                kept.append(line)
        except (json.JSONDecodeError, KeyError):
            continue  # a line cut short by a crash
    backup = run_dir / f"metrics.jsonl.before-resume-{step}"
    shutil.copyfile(path, backup)
    tmp = run_dir / "metrics.jsonl.tmp"
    tmp.write_text("".join(line + "\n" for line in kept))
    tmp.replace(path)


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
