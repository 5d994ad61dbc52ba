"""Matmul FLOPs per plan and per update of each variant, counted in the lowered (loop-free)
computations at the given model size (`bench.matmul_gflop`): no device needed, nothing compiled.

    PYTHONPATH=$PWD python benchmarks/flops.py task=h1hand-walk size=5M num_envs=16

Prints one row per algo and the compute floor of a plan and an update at the matmul rates
given as RATES (TFLOP/s; default the H100's float32 rates of `gem-mjx bench hardware` in
PERFORMANCE.md: 18.3 at 512 rows, latency-bound, and 226 at 65536 rows).
"""

import os
import sys

from gem_mjx import config as config_lib
from gem_mjx.host import bench
from gem_mjx.train import make_env, make_train

ALGOS = ("tdmpc2", "pompc", "gem_no_gpd", "gem", "bmpc", "pompc_lr")


def main(args):
    rates = [float(r) for r in os.environ.get("RATES", "18.3 226").split()]
    print("| algo | plan GFLOP (num_envs envs) | update GFLOP | " + " | ".join(
        f"floor ms plan / update @ {r:g} TFLOP/s" for r in rates) + " |")
    for algo in ALGOS:
        cfg = config_lib.validate(config_lib.load([f"algo={algo}", *args]))
        trainer = make_train(cfg, make_env(cfg))
        plan, update = bench.stage_gflops(trainer)
        floors = " | ".join(f"{plan / r:.3f} / {update / r:.3f}" for r in rates)  # GFLOP / (TFLOP/s) = ms
        print(f"| {algo} | {plan:.2f} | {update:.3f} | {floors} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
