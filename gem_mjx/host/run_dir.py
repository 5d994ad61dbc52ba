"""The run-dir format: what ``gem-mjx train`` writes into ``RUN_DIR`` and how it is read back.

    RUN_DIR/config.yaml      the fully resolved config (rewritten on resume with its safe changes)
    RUN_DIR/metrics.jsonl    one JSON object per seed per log point: ``step``, ``seed``,
                             ``wall_s`` and metric keys (``null`` where not finite); a frozen
                             seed's records say ``frozen``, ``frozen_step``, ``frozen_cause``
    RUN_DIR/metrics.jsonl.before-resume-<step>   the whole file as it was before a resume
    RUN_DIR/summary.json     per seed its last evaluation return and whether it froze; whether
                             the job stopped because every seed froze
    RUN_DIR/checkpoints/     see :mod:`gem_mjx.host.checkpoint`
    RUN_DIR/recordings/      see :mod:`gem_mjx.host.recording`

This module is the one writer (:class:`MetricsLog`) and the one reader (:func:`read_metrics`)
of ``metrics.jsonl``: the train loop, ``gem-mjx report`` and the recordings all go through it.
It imports no JAX.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

from gem_mjx import config as config_lib
from gem_mjx.config import Config, ConfigError

METRICS = "metrics.jsonl"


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


def json_float(value) -> float | None:
    """``value`` as a float for JSON: None where it is not finite."""
    value = float(value)
    return value if math.isfinite(value) else None


# Keys of a metrics record that time the run or measure its memory (they differ between two
# runs of the same job): the first chunk's and the evaluation program's compile, memory peaks.
TIMING_KEYS = ("wall_s", "compile_s", "eval_compile_s", "eval_compile_wait_s", "peak_memory_bytes", "peak_memory_of")


def seed_records(cfg: Config, step: int, wall: float, summary: dict | None, eval_returns, frozen: dict,
                 extra: dict | None = None) -> list[dict]:
    """The ``metrics.jsonl`` records of one log point, one per seed: the chunk's ``summary``
    (``[seeds]`` arrays; ``health/*`` keys are not logged), the evaluation returns if one ran,
    ``extra`` keys (the first chunk's compile time and peak memory, the evaluation program's compile
    time and how long the first evaluation waited for it) and each frozen seed's
    freeze (``frozen``: seed index -> {"step", "cause"})."""
    records = []
    for seed in range(cfg.train.seeds):
        record = {"step": step, "seed": cfg.train.seed + seed, "wall_s": round(wall, 3), **(extra or {})}
        for name, values in (summary or {}).items():
            if not name.startswith("health/"):
                # a frozen seed's training metrics are those of its rejected updates: not logged
                record[name] = None if seed in frozen else json_float(values[seed])
        if summary is not None and summary["train/episodes"][seed] == 0:
            record["train/return"] = None
        if seed in frozen:
            record.update({"frozen": True, "frozen_step": frozen[seed]["step"], "frozen_cause": frozen[seed]["cause"]})
        if eval_returns is not None:
            record["eval/return"] = json_float(eval_returns[seed])
        records.append(record)
    return records


class MetricsLog:
    """Appends records to ``RUN_DIR/metrics.jsonl``, flushed after every batch, so that an
    interrupted run keeps everything it logged."""

    def __init__(self, run_dir: Path):
        self._file = (Path(run_dir) / METRICS).open("a")

    def append(self, records: list[dict]) -> None:
        for record in records:
            self._file.write(json.dumps(record) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _parsed_lines(path: Path, strict: bool = False):
    """``(line, record)`` for each line of a metrics file, ``record`` None where the line is
    not JSON (the last line of a run killed mid-write), or with ``strict`` a ConfigError
    naming the file and line (blank lines are skipped then)."""
    for number, line in enumerate(path.read_text().splitlines(), 1):
        try:
            yield line, json.loads(line)
        except json.JSONDecodeError:
            if strict and line.strip():
                raise ConfigError(f"{path}:{number} is not valid JSON (truncated write?)") from None
            yield line, None


def read_metrics(run_dir: str | Path, strict: bool = False) -> list[dict]:
    """The records of ``RUN_DIR/metrics.jsonl`` in file order ([] without the file). A line
    that is not JSON (the last line of a run killed mid-write) is skipped, or with ``strict``
    refused with a ConfigError naming the file and line."""
    path = Path(run_dir) / METRICS
    if not path.exists():
        return []
    return [record for _, record in _parsed_lines(path, strict) if record is not None]


def keep_metrics_until(run_dir: Path, step: int) -> None:
    """Before resuming at ``step``: metrics.jsonl keeps the records up to ``step`` (those after
    it will be logged again), as they were written; the whole previous file is kept beside it."""
    path = run_dir / METRICS
    if not path.exists():
        return
    kept = [line for line, record in _parsed_lines(path)
            if isinstance(record, dict) and "step" in record and record["step"] <= step]
    backup = run_dir / f"{METRICS}.before-resume-{step}"
    shutil.copyfile(path, backup)
    tmp = run_dir / f"{METRICS}.tmp"
    tmp.write_text("".join(line + "\n" for line in kept))
    tmp.replace(path)


def write_summary(run_dir: Path, cfg: Config, step: int, seconds: float, stopped: bool, final, frozen,
                  allowed, out_of_range: list[dict], stop_cause: str | None = None) -> None:
    """``summary.json``: per seed its last evaluation return and whether (and why) it froze
    (``frozen_at_restore``: at the very step its checkpoint was restored from); the value range
    the rewards allow (``allowed``, a :class:`~gem_mjx.host.value_range.ValueRange`), the logged
    value estimates that left it (``out_of_range``); ``all_frozen`` and ``stop_cause`` when the
    job stopped because every seed froze."""
    seeds = [{"seed": cfg.train.seed + i, "final_eval_return": None if final is None else final[i],
              "frozen": i in frozen, **({"frozen_step": frozen[i]["step"], "frozen_cause": frozen[i]["cause"],
                                         "frozen_at_restore": bool(frozen[i].get("restored"))}
                                        if i in frozen else {})} for i in range(cfg.train.seeds)]
    summary = {"algo": cfg.train.algo, "task": cfg.env.task, "steps": step, "seconds": round(seconds, 1),
               "stopped": stopped, "all_frozen": stop_cause is not None, "stop_cause": stop_cause, "seeds": seeds,
               "value_range": [json_float(allowed.low), json_float(allowed.high)], "out_of_range": out_of_range}
    tmp = run_dir / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1) + "\n")
    tmp.replace(run_dir / "summary.json")
