"""Evaluation episodes recorded as arrays, on device, for recordings (:mod:`viz.record`).

``make_recorder(trainer, episodes)`` returns a jitted ``record(seed_carry, key)`` that plays
``episodes`` evaluation episodes of one seed's agent (planning in eval mode, no auto-reset:
an env that is done keeps its last state) and returns per step the bodies' world poses, the
reward and each ``reward/<term>``, and what the planner chose. :func:`save_npz` /
:func:`load_npz` store that with what is needed to rebuild the model anywhere (task name and
env overrides), so that a machine without rerun (the GPU one) can record and another convert.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from gem_mjx import evaluation

FORMAT = "gem-mjx rollout v1"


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


def make_recorder(trainer, episodes: int):
    """A jitted ``record(seed_carry, key) -> dict of arrays`` for one seed (unbatched carry):
    the evaluation episodes of :func:`gem_mjx.evaluation.unroll`, with each step's body poses
    and what the planner chose."""
    env, cfg, model = trainer.env, trainer.cfg, trainer.model

    def observe(state, stepped, plan):
        return {"frame": (state.data.xpos, state.data.xquat), "terms": stepped.metrics, "selected": plan.selected,
                "branch_values": plan.branch_values, "first_action_means": plan.branch_means[:, :, 0]}

    def record(seed_carry, key):
        first, out = evaluation.unroll(env, seed_carry.agent, key, episodes, model, cfg, trainer.discount, observe)
        out["xpos"] = jnp.concatenate([first.data.xpos[None], out["frame"][0]])
        out["xquat"] = jnp.concatenate([first.data.xquat[None], out["frame"][1]])
        out["alive"] = jnp.concatenate([jnp.ones((1, episodes), bool), out["alive"]])
        del out["frame"]
        return out

    return jax.jit(record)


def record_rollout(trainer, carry, seed_index: int, episodes: int, key, label: str, recorder=None) -> Rollout:
    """Play ``episodes`` evaluation episodes of seed ``seed_index`` of ``carry``; to host."""
    seed_carry = jax.tree.map(lambda x: x[seed_index], carry.seeds)
    recorder = recorder or make_recorder(trainer, episodes)
    out = jax.device_get(recorder(seed_carry, key))
    cfg = trainer.cfg
    overrides = {k: v for k, v in (("episode_length", cfg.env.episode_length),
                                   ("action_repeat", cfg.env.action_repeat)) if v is not None}
    return Rollout(task=cfg.env.task, env_overrides=overrides, dt=float(trainer.env.dt), algo=cfg.train.algo,
                   label=label, xpos=out["xpos"], xquat=out["xquat"], alive=out["alive"], reward=out["reward"],
                   terms=dict(out["terms"]), selected=out["selected"], branch_values=out["branch_values"],
                   first_action_means=out["first_action_means"])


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
    from gem_mjx.config import ConfigError

    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
        meta = json.loads(str(data["meta"]))
    except (OSError, ValueError, KeyError) as err:
        raise ConfigError(f"{path} is not a gem-mjx rollout .npz ({err})") from None
    if meta.get("format") != FORMAT:
        raise ConfigError(f"{path} has format {meta.get('format')!r}; this version reads {FORMAT!r}")
    rollout = Rollout(task=meta["task"], env_overrides=meta["env_overrides"], dt=meta["dt"], algo=meta["algo"],
                      label=meta["label"], xpos=data["xpos"], xquat=data["xquat"], alive=data["alive"],
                      reward=data["reward"], terms={k: data[f"term:{k}"] for k in meta["terms"]},
                      selected=data["selected"], branch_values=data["branch_values"],
                      first_action_means=data["first_action_means"])
    return rollout, meta["training"]
