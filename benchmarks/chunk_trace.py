"""Trace (not compile) a training config's chunk: seconds of Python tracing, and how many
times the update's Python code ran while tracing.

    PYTHONPATH=$PWD python benchmarks/chunk_trace.py algo=gem task=cartpole-swingup preset=tiny

Tracing is paid on every compile and again on every persistent-cache hit (a cached chunk
loads in 24-51 s on a GPU, mostly tracing), so it counts apart from XLA's compile. Run twice
with and without a change on a quiet machine: the trace time varies with the CPU's load.
"""

import sys
import time

import jax

from gem_mjx import config as config_lib
from gem_mjx import train


def main(args):
    cfg = config_lib.validate(config_lib.load(args))
    traced = []
    one_update = train.SeedStep.one_update

    def counted(self, *a, **k):  # counts the update's Python runs while the chunk traces
        traced.append(1)
        return one_update(self, *a, **k)

    train.SeedStep.one_update = counted
    trainer = train.make_train(cfg, train.make_env(cfg))
    carry = trainer.init(cfg.train.seed)
    chunk = getattr(trainer.chunk, "__wrapped__", trainer.chunk)
    start = time.perf_counter()
    jax.jit(chunk).trace(carry)
    print(f"{cfg.train.algo} on {cfg.env.task} ({jax.devices()[0].device_kind}): chunk traced in "
          f"{time.perf_counter() - start:.1f} s, the update's code ran {len(traced)} time(s)")


if __name__ == "__main__":
    main(sys.argv[1:])
