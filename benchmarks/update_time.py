"""Wall time of one gradient update alone (batch sampling included), jitted, on the current
device: the median of REPEATS calls of CALLS updates each, after a warm-up call; and the size
of one update's program (matmuls in its StableHLO, kernels of the compiled program), which
fusing levers change on any device.

    PYTHONPATH=$PWD python benchmarks/update_time.py algo=gem task=h1hand-walk size=5M num_envs=16

Run it from two checkouts (PYTHONPATH at each) to compare a code change on the same machine.
The replay holds the initial rows only: the update's cost does not depend on what it samples.
"""

import os
import statistics
import sys
import time

import jax

from gem_mjx import config as config_lib
from gem_mjx.host import bench
from gem_mjx.train import make_env, make_train


def main(args):
    calls, repeats = int(os.environ.get("CALLS", "4")), int(os.environ.get("REPEATS", "5"))
    cfg = config_lib.validate(config_lib.load(args))
    trainer = make_train(cfg, make_env(cfg))
    seed = jax.tree.map(lambda x: x[0], trainer.init(cfg.train.seed).seeds)

    def updates(agent, replay, key):
        def body(i, state):
            return trainer.stages["update"](state, replay, i + 1, jax.random.fold_in(key, i))[0]

        return jax.lax.fori_loop(0, calls, body, agent).params

    one = lambda agent, replay, key: trainer.stages["update"](agent, replay, 1, key)[0].params  # noqa: E731
    lowered = jax.jit(one).lower(seed.agent, seed.replay, jax.random.PRNGKey(0))
    dots = lowered.as_text().count("stablehlo.dot_general")
    kernels = bench.count_kernels(lowered.compile())

    start = time.perf_counter()
    compiled = jax.jit(updates).lower(seed.agent, seed.replay, jax.random.PRNGKey(0)).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(seed.agent, seed.replay, jax.random.PRNGKey(0)))
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(seed.agent, seed.replay, jax.random.PRNGKey(i + 1)))
        times.append(time.perf_counter() - start)
    ms = 1000 * statistics.median(times) / calls
    print(f"update row: | {jax.devices()[0].device_kind} | {cfg.train.algo} | {cfg.env.task} | {cfg.model.size} |"
          f" {ms:.1f} ms per update | compile {compile_s:.1f} s | {calls} x {repeats} | {dots} matmuls |"
          f" {kernels} kernels |")


if __name__ == "__main__":
    main(sys.argv[1:])
