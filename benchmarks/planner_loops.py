"""Time one batched plan (TD-MPC2, given model size) with the MPPI iterations as a lax.scan
or fully unrolled.

    PYTHONPATH=$PWD python benchmarks/planner_loops.py [num_envs] [size]
"""

import sys
import time

import jax
import jax.numpy as jnp

from gem_mjx import acting, agent, config
from gem_mjx.world_model import WorldModel


def time_plan(cfg, num_envs, obs_dim=67, action_dim=21, repeats=5):
    model = WorldModel(cfg.model, obs_dim, action_dim)
    state = agent.init_agent(jax.random.PRNGKey(0), model, cfg)
    obs = jax.random.normal(jax.random.PRNGKey(1), (num_envs, obs_dim))
    prev = jnp.zeros((num_envs, cfg.planner.horizon, action_dim))
    first = jnp.zeros(num_envs, bool)
    fn = jax.jit(lambda s, o, k: acting.act(s, o, prev, first, k, model, cfg, 0.99))
    start = time.perf_counter()
    compiled = fn.lower(state, obs, jax.random.PRNGKey(2)).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(state, obs, jax.random.PRNGKey(3)))
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(state, obs, jax.random.PRNGKey(4 + i)))
        times.append(time.perf_counter() - start)
    return compile_s, 1000 * min(times)


def main():
    num_envs = int(sys.argv[1]) if len(sys.argv) > 1 else 16
    size = sys.argv[2] if len(sys.argv) > 2 else "5M"
    print(f"device {jax.devices()[0].device_kind}, {num_envs} envs, model {size}, 512 samples, 8 iterations")
    for unroll in (False, True):
        cfg = config.load([f"size={size}", f"unroll_iterations={str(unroll).lower()}"])
        compile_s, ms = time_plan(cfg, num_envs)
        print(f"unroll_iterations={unroll!s:5s}  compile {compile_s:6.1f} s  plan {ms:8.2f} ms", flush=True)


if __name__ == "__main__":
    main()
