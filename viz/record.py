"""A rollout written as a Rerun recording (``.rrd``), or as an ``.npz`` where rerun is missing.

One code path for both outputs: the host plays the episodes into a :class:`viz.rollout.Rollout`
of numpy arrays (:mod:`gem_mjx.host.recording`, for ``gem-mjx record`` and ``logging.record``)
and calls :func:`write` with it, the run's ``metrics.jsonl`` records, the names of the curves
to draw and the MuJoCo model. With rerun-sdk installed that becomes a ``.rrd`` right away
(:mod:`viz.rerun_log`), without it an ``.npz`` that ``gem-mjx record --from-npz FILE.npz``
turns into the same ``.rrd`` on any machine with the ``viz`` extra. rerun is imported only
when a ``.rrd`` is written, so this module imports without rerun-sdk.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

from viz import rollout as rollout_lib


def rerun_available() -> bool:
    try:
        import rerun  # noqa: F401
    except ImportError:
        return False
    return True


def recording_id(rollout) -> str:
    # The same id for a direct recording and its npz conversion, so that the files compare equal.
    return f"gem-mjx/{rollout.algo}/{rollout.task}/{rollout.label}"


def write(rollout, out: Path, training: list[dict] | None, mj_model, training_metrics: Iterable[str],
          echo=print) -> Path:
    """``out`` as ``.rrd`` if rerun is installed, else the arrays as ``out`` with ``.npz``.

    Args:
      rollout: the episodes (:class:`viz.rollout.Rollout`).
      out: the ``.rrd`` path (its ``.npz`` sibling without rerun).
      training: ``metrics.jsonl`` records (dicts with ``step`` and ``seed``), or None.
      mj_model: the MuJoCo model the rollout was played in (only read for a ``.rrd``).
      training_metrics: which keys of ``training`` become curves in the ``.rrd``.
      echo: where the one-line message goes.

    Returns:
      the path written.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not rerun_available():
        npz = rollout_lib.save_npz(rollout, out.with_suffix(".npz"), training)
        echo(f"rerun-sdk is not installed: saved the rollout arrays to {npz}; on a machine with"
             f" `pip install 'gem-mjx[viz]'` run: gem-mjx record --from-npz {npz} out={out.with_suffix('.rrd')}")
        return npz
    from viz import rerun_log

    path = rerun_log.write_recording(out.with_suffix(".rrd"), rollout, mj_model, training,
                                     recording_id=recording_id(rollout), training_metrics=training_metrics)
    echo(f"wrote {path} (open it with: rerun {path})")
    return path
