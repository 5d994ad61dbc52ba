"""Train one algorithm variant briefly on CPU and print what the tests inspect, as JSON.

Run as a subprocess by tests/test_variants.py, so that two variants compile at once:

    python tests/helpers/variant_run.py ALGO [key=value ...]
"""

import json
import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402

_CACHE = Path(os.environ.get("GEM_MJX_JAX_CACHE", Path.home() / ".cache" / "gem-mjx" / "jax"))
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)

from gem_mjx import config, train  # noqa: E402

ARGS = ["preset=tiny", "task=cartpole-swingup", "seed_steps=200", "steps=400", "log_every=200", "capacity=4000",
        "progress=false"]


def main(algo: str, extra: list[str]) -> None:
    cfg = config.validate(config.load([f"algo={algo}"] + ARGS + extra))
    trainer = train.make_train(cfg, train.make_env(cfg))
    carry = trainer.init(cfg.train.seed)
    initial_policies = _policy_leaves(carry)
    chunks, after_pretraining = [], {}
    for i in range(cfg.train.steps // trainer.schedule.steps_per_chunk):
        carry, summary = trainer.chunk(carry)
        chunks.append({k: np.asarray(v).tolist() for k, v in summary.items()})
        if i == 0:  # the seed phase and its pretraining updates
            after_pretraining = {
                "policies_changed": any(not np.array_equal(a, b) for a, b in zip(initial_policies, _policy_leaves(carry))),
                "planned_rows": int(np.asarray(carry.seeds.replay.planned).sum()),
                "updates": int(np.asarray(summary["train/updates"])[0]),
            }
    leaves = jax.tree.leaves(carry.seeds.agent.params)
    print(json.dumps({
        "algo": cfg.train.algo,
        "chunks": chunks,
        "param_parts": sorted(carry.seeds.agent.params),
        "policy_roles": list(trainer.model.policy_roles),
        "q_roles": list(trainer.model.q_roles),
        "q_heads": int(jax.tree.leaves(carry.seeds.agent.params["qs"])[0].shape[1]),
        "plan_mean_shape": list(carry.seeds.plan_mean.shape),
        "params_finite": bool(all(np.isfinite(np.asarray(x)).all() for x in leaves)),
        "after_pretraining": after_pretraining,
        "seed_steps": trainer.schedule.seed_steps,
        "pretrain_updates": trainer.schedule.pretrain_updates,
    }))


def _policy_leaves(carry):
    params = carry.seeds.agent.params
    return [np.asarray(x) for x in jax.tree.leaves(params["policies"])]


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
