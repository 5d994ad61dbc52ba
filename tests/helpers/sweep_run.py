"""Train small seed sweeps on CPU with `gem_mjx.host.loop.train`; print one JSON line per run.

Run as a subprocess by tests/test_sweeps.py, so that a process can see two (forced) host
devices and two processes compile at once:

    python tests/helpers/sweep_run.py OUT_DIR '[{"name": "a", "args": ["seeds=4"], "poison": 1}, ...]'

``poison``: the index of a seed whose first encoder kernel is multiplied by 1e30 after init,
finite until its first gradient update overflows (a forced divergence).
"""

import json
import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

_CACHE = Path(os.environ.get("GEM_MJX_JAX_CACHE", Path.home() / ".cache" / "gem-mjx" / "jax"))
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)

import numpy as np  # noqa: E402

from gem_mjx import config  # noqa: E402
from gem_mjx.host import loop  # noqa: E402

ARGS = ["algo=tdmpc2", "preset=tiny", "task=cartpole-balance", "num_envs=2", "seed_steps=100", "steps=200",
        "log_every=50", "eval_every=100", "eval_episodes=2", "capacity=1000", "progress=false"]


def poison(index: int):
    def apply(carry):
        params = carry.seeds.agent.params
        path, leaf = next((p, x) for p, x in jax.tree_util.tree_flatten_with_path(params)[0]
                          if "enc" in jax.tree_util.keystr(p) and "kernel" in jax.tree_util.keystr(p))
        scaled = leaf.at[index].multiply(1e30)
        params = jax.tree_util.tree_map_with_path(lambda p, x: scaled if p == path else x, params)
        return carry.replace(seeds=carry.seeds.replace(agent=carry.seeds.agent.replace(params=params)))
    return apply


def main(out: str, runs: list[dict]) -> None:
    for spec in runs:
        run_dir = Path(out) / spec["name"]
        cfg = config.load(ARGS + spec["args"] + [f"run_dir={run_dir}"])
        messages = []
        result = loop.train(cfg, echo=messages.append,
                            prepare_carry=poison(spec["poison"]) if "poison" in spec else None)
        params = [np.concatenate([np.asarray(x[i], np.float64).ravel()
                                  for x in jax.tree.leaves(result.carry.seeds.agent.params)])
                  for i in range(cfg.train.seeds)]
        print(json.dumps({"name": spec["name"], "run_dir": str(run_dir), "messages": messages,
                          "devices": int(result.trainer.mesh.devices.size), "frozen": result.frozen,
                          "params": [p.tolist() for p in params]}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], json.loads(sys.argv[2]))
