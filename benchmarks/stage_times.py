"""Plan, physics and update of a training config timed alone at its shapes, every seed at once,
without compiling the training chunk: the stage profile of `gem-mjx bench train stages=true`
in a fraction of its time (no chunk, no FLOP counts). Each stage prints as soon as it is timed.

    PYTHONPATH=$PWD python benchmarks/stage_times.py algo=gem task=h1hand-walk size=5M num_envs=16 seeds=8

The stages run on the initial carry: the replay holds its initial rows only, since an update's
cost does not depend on what it samples (as in benchmarks/update_time.py). ms per env step
counts one plan, one physics step and `updates_per_step` updates per scan step of num_envs envs.
"""

import sys
import time

import jax

from gem_mjx import config as config_lib
from gem_mjx.host import bench
from gem_mjx.train import make_env, make_train


def main(args):
    cfg = config_lib.validate(config_lib.load(args))
    trainer = make_train(cfg, make_env(cfg))
    seeds = trainer.init(cfg.train.seed).seeds
    num_envs, updates = cfg.env.num_envs, trainer.schedule.updates_per_step
    print(f"{bench.device_name()}: {cfg.train.algo} {cfg.env.task} {cfg.model.size} num_envs={num_envs} "
          f"seeds={cfg.train.seeds} utd={cfg.train.utd} ({updates} updates per scan step)", flush=True)
    per_env_step = {}
    for name, program in bench.stage_programs(trainer).items():
        start = time.perf_counter()
        ms = bench.time_stage(program, seeds)
        calls = updates if name == "update" else 1
        per_env_step[name] = ms * calls / num_envs
        print(f"stage row: | {name} | {ms:.3f} ms per call | {calls} per scan step | "
              f"{per_env_step[name]:.3f} ms per env step | compiled and timed in {time.perf_counter() - start:.1f} s |",
              flush=True)
    print(f"stage row: | sum | {sum(per_env_step.values()):.3f} ms per env step |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
