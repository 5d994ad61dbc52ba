"""Evaluation episodes as host arrays (:class:`Rollout`), the data every recording is made of.

The host plays them (:func:`gem_mjx.host.recording.record_rollout`: one seed's agent planning
in eval mode, no auto-reset, an env that is done keeps its last state) and hands over per step
the bodies' world poses, the reward and each ``reward/<term>``, and what the planner chose.
:func:`save_npz` / :func:`load_npz` store that with what is needed to rebuild the model
anywhere (task name and env overrides), so that a machine without rerun (the GPU one) can
record and another convert. Numpy only: no JAX, nothing from ``gem_mjx``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

FORMAT = "gem-mjx rollout v1"


class RolloutFileError(ValueError):
    """A file is not a rollout ``.npz`` of this version. The message is one line."""


@dataclasses.dataclass
class Rollout:
    """``episodes`` episodes of ``steps + 1`` frames (the reset frame, then one per step).

    Arrays (episode axis second: ``[T, E, ...]``): ``xpos`` float[T+1, E, nbody, 3] and
    ``xquat`` float[T+1, E, nbody, 4] (w, x, y, z) world poses; ``alive`` bool[T+1, E] (the
    frame belongs to the episode: up to and including the step that ended it); ``reward``
    float[T, E]; ``terms`` {``reward/<term>``: float[T, E]}; ``selected`` int[T, E] (the
    executed MPPI branch: 0 = pi_s, 1 = pi_bc); ``branch_values`` float[T, E, branches];
    ``first_action_means`` float[T, E, branches, A] (each branch's planned first action).
    """

    task: str
    env_overrides: dict
    dt: float  # seconds per agent step
    algo: str
    label: str  # what agent played, e.g. "checkpoint step 500000" or "untrained agent (no checkpoint)"
    xpos: np.ndarray
    xquat: np.ndarray
    alive: np.ndarray
    reward: np.ndarray
    terms: dict[str, np.ndarray]
    selected: np.ndarray
    branch_values: np.ndarray
    first_action_means: np.ndarray

    @property
    def steps(self) -> int:
        return self.reward.shape[0]

    @property
    def episodes(self) -> int:
        return self.reward.shape[1]

    def episode_return(self, e: int) -> float:
        return float(np.sum(self.reward[:, e] * self.alive[1:, e]))


def save_npz(rollout: Rollout, path: str | Path, training: list[dict] | None = None) -> Path:
    """Rollout arrays, and optionally the run's ``metrics.jsonl`` records, in one ``.npz``."""
    path = Path(path)
    meta = {"format": FORMAT, "task": rollout.task, "env_overrides": rollout.env_overrides, "dt": rollout.dt,
            "algo": rollout.algo, "label": rollout.label, "terms": sorted(rollout.terms), "training": training or []}
    arrays = {f"term:{k}": v for k, v in rollout.terms.items()}
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, meta=np.array(json.dumps(meta)), xpos=rollout.xpos, xquat=rollout.xquat,
                        alive=rollout.alive, reward=rollout.reward, selected=rollout.selected,
                        branch_values=rollout.branch_values, first_action_means=rollout.first_action_means, **arrays)
    tmp.replace(path)
    return path


def load_npz(path: str | Path) -> tuple[Rollout, list[dict]]:
    """The rollout and the ``metrics.jsonl`` records saved by :func:`save_npz`; a
    :class:`RolloutFileError` if ``path`` is not such a file."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
        meta = json.loads(str(data["meta"]))
    except (OSError, ValueError, KeyError) as err:
        raise RolloutFileError(f"{path} is not a gem-mjx rollout .npz ({err})") from None
    if meta.get("format") != FORMAT:
        raise RolloutFileError(f"{path} has format {meta.get('format')!r}; this version reads {FORMAT!r}")
    rollout = Rollout(task=meta["task"], env_overrides=meta["env_overrides"], dt=meta["dt"], algo=meta["algo"],
                      label=meta["label"], xpos=data["xpos"], xquat=data["xquat"], alive=data["alive"],
                      reward=data["reward"], terms={k: data[f"term:{k}"] for k in meta["terms"]},
                      selected=data["selected"], branch_values=data["branch_values"],
                      first_action_means=data["first_action_means"])
    return rollout, meta["training"]
