"""Memory traffic of one update, estimated from its compiled program (on the CPU, no device needed):
XLA's bytes-accessed total, and the ops that move the most bytes (`bench.entry_traffic`:
each op's output plus its operands, what one kernel reads and writes), with their shapes and
where in the model they come from.

    PYTHONPATH=$PWD python benchmarks/update_traffic.py algo=gem task=h1hand-walk size=5M num_envs=16

TOP=N (default 25) ops are listed. On a GPU machine it compiles for the GPU; the CPU's fusion is
not the GPU's, so CPU figures estimate what a GPU update moves, they are not a GPU measurement. XLA's total counts the whole replay
as the operand of each gather from it; the ops' sum counts the rows gathered.
"""

import os
import sys

from gem_mjx import config as config_lib
from gem_mjx.host import bench
from gem_mjx.train import make_env, make_train


def main(args):
    cfg = config_lib.validate(config_lib.load(args))
    _, update = bench.lowered_stages(make_train(cfg, make_env(cfg)))
    compiled = update.compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    ops = bench.entry_traffic(compiled)
    print(f"{cfg.train.algo}: XLA's bytes accessed {cost['bytes accessed'] / 1e9:.3f} GB per update;"
          f" its ops {sum(b for b, _, _ in ops) / 1e9:.3f} GB in {len(ops)} ops;"
          f" matmuls {bench.matmul_gflop(update):.2f} GFLOP")
    print("| MB | shape | source |\n|---|---|---|")
    for nbytes, shape, source in ops[:int(os.environ.get("TOP", "25"))]:
        print(f"| {nbytes / 1e6:.1f} | `{shape}` | {source.replace('jit(<lambda>)/', '')[-120:]} |")


if __name__ == "__main__":
    main(sys.argv[1:])
