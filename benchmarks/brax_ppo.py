"""brax's PPO on a gem-mjx task for as long as a time limit allows: its learning curve.

An algorithm that nobody here wrote, trained on the MJX port (issue 60). The defaults are
brax's massively parallel settings for its humanoid (2048 envs, batch 1024, 32 minibatches,
unroll 10, 8 updates per batch, discount 0.97, lr 3e-4, entropy 1e-3, reward scaling 0.1,
normalized observations) on HumanoidBench's 1000-step episodes. Training runs in epochs of
``--steps-per-eval`` env steps, each followed by brax's evaluation (``--eval-envs`` episodes);
it stops before an epoch that would end past ``--time-limit`` seconds (counted from the start,
compiles included). Writes ``OUT/brax_ppo_<task>.json`` (settings, device, curve) and ``.csv``
(env_steps, eval_return, eval_return_std, wall_s) and prints the curve as a table. On a GPU:

    python benchmarks/brax_ppo.py --task h1hand-stand --out /tmp/out
    python benchmarks/brax_ppo.py --task h1-stand --out /tmp/out

tests/test_brax.py runs :func:`main` with tiny settings on cartpole-balance on the CPU.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout: envs importable

import envs  # noqa: E402


class _OutOfTime(Exception):
    """Raised from brax's progress callback to end training before the next epoch."""


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="h1hand-stand", help="a gem-mjx task (gem-mjx tasks lists them)")
    p.add_argument("--out", default="/tmp/out", help="directory for the JSON and CSV curve")
    p.add_argument("--time-limit", type=float, default=540.0, help="seconds, compiles included")
    p.add_argument("--steps-per-eval", type=int, default=1_000_000, help="env steps per epoch (rounded up)")
    p.add_argument("--max-evals", type=int, default=100, help="at most this many epochs")
    p.add_argument("--episode-length", type=int, default=1000)
    p.add_argument("--num-envs", type=int, default=2048)
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--num-minibatches", type=int, default=32)
    p.add_argument("--unroll-length", type=int, default=10)
    p.add_argument("--updates-per-batch", type=int, default=8)
    p.add_argument("--learning-rate", type=float, default=3e-4)
    p.add_argument("--entropy-cost", type=float, default=1e-3)
    p.add_argument("--discounting", type=float, default=0.97)
    p.add_argument("--reward-scaling", type=float, default=0.1)
    p.add_argument("--eval-envs", type=int, default=128)
    p.add_argument("--policy-layers", type=int, nargs="+", default=[32, 32, 32, 32], help="brax's default")
    p.add_argument("--value-layers", type=int, nargs="+", default=[256, 256, 256, 256, 256], help="brax's default")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def steps_per_epoch(args) -> int:
    """Env steps of one epoch: whole training steps (batch x minibatches x unroll)."""
    per_training_step = args.batch_size * args.num_minibatches * args.unroll_length
    return -(-args.steps_per_eval // per_training_step) * per_training_step


def train(args) -> dict:
    """Train until the time limit; the result with its curve (one row per evaluation)."""
    import jax
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    envs.register_brax()  # before brax's trainers: JAX >= 0.10 lacks a function they call
    from brax import envs as brax_envs

    env = brax_envs.get_environment(args.task)
    epoch = steps_per_epoch(args)
    curve, start = [], time.perf_counter()

    def progress(step, metrics):
        wall = time.perf_counter() - start
        curve.append({"env_steps": int(step), "eval_return": float(metrics["eval/episode_reward"]),
                      "eval_return_std": float(metrics["eval/episode_reward_std"]), "wall_s": round(wall, 2)})
        print(f"{step:>12d} steps  return {curve[-1]['eval_return']:9.2f}  {wall:8.1f} s", flush=True)
        last_epoch = wall - curve[-2]["wall_s"] if len(curve) > 1 else 0.0
        if step > 0 and wall + last_epoch > args.time_limit:
            raise _OutOfTime

    stopped_early = True
    try:
        ppo.train(
            env, num_timesteps=epoch * args.max_evals, num_evals=args.max_evals + 1,
            episode_length=args.episode_length, num_envs=args.num_envs, batch_size=args.batch_size,
            num_minibatches=args.num_minibatches, unroll_length=args.unroll_length,
            num_updates_per_batch=args.updates_per_batch, learning_rate=args.learning_rate,
            entropy_cost=args.entropy_cost, discounting=args.discounting, reward_scaling=args.reward_scaling,
            normalize_observations=True, num_eval_envs=args.eval_envs, seed=args.seed,
            network_factory=functools.partial(ppo_networks.make_ppo_networks,
                                              policy_hidden_layer_sizes=tuple(args.policy_layers),
                                              value_hidden_layer_sizes=tuple(args.value_layers)),
            progress_fn=progress)
        stopped_early = False
    except _OutOfTime:
        pass
    return {"task": args.task, "algorithm": "brax PPO (brax.training.agents.ppo)", "device": str(jax.devices()[0]),
            "jax": jax.__version__, "settings": vars(args), "steps_per_eval": epoch,
            "stopped_by_time_limit": stopped_early, "wall_s": round(time.perf_counter() - start, 2), "curve": curve}


def write(result: dict, out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"brax_ppo_{result['task']}"
    stem.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    with stem.with_suffix(".csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["env_steps", "eval_return", "eval_return_std", "wall_s"])
        writer.writeheader()
        writer.writerows(result["curve"])
    return stem.with_suffix(".json"), stem.with_suffix(".csv")


def table(result: dict) -> str:
    rows = [f"brax PPO on {result['task']} ({result['device']}, {result['settings']['num_envs']} envs), "
            f"{result['wall_s']:.0f} s", "| env steps | eval return | std | wall s |", "|---:|---:|---:|---:|"]
    rows += [f"| {r['env_steps']} | {r['eval_return']:.1f} | {r['eval_return_std']:.1f} | {r['wall_s']:.0f} |"
             for r in result["curve"]]
    return "\n".join(rows)


def main(argv=None) -> dict:
    envs.set_cpu_xla_flags()  # before JAX's first computation; XLA:GPU ignores it
    args = parse_args(argv)
    if args.task not in envs.names():
        raise SystemExit(f"unknown task '{args.task}'; valid tasks: {', '.join(envs.names())}")
    result = train(args)
    paths = write(result, Path(args.out))
    print(table(result))
    print("wrote", *paths)
    return result


if __name__ == "__main__":
    main()
