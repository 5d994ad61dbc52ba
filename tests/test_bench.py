"""The benchmarks (host/bench.py, benchmarks/matrices/): the kernel count read from compiled HLO
follows the program, matmul FLOPs are counted per call, the gates' shared-latent Q cuts the
update's FLOPs, and every line of the GPU benchmark matrices is a valid command. (That the shared-latent Q equals the plain Q and
that bf16 matmuls change only the matmuls is tested in test_world_model.py and
test_planner.py.)"""

import re
from pathlib import Path

import pytest

from gem_mjx import cli
from gem_mjx import config as config_lib
from gem_mjx.host import bench


def test_kernel_count_follows_the_program():
    few, many = bench.count_kernels(bench.dot_chain(2)[0]), bench.count_kernels(bench.dot_chain(12)[0])
    assert 2 <= few < many
    assert many - few >= 10  # one more kernel per dependent matmul


def test_traffic_counts_each_ops_operands_and_output_and_only_the_gathered_replay_rows():
    import jax
    import jax.numpy as jnp

    x, w = jnp.ones((128, 64)), jnp.ones((64, 32))
    ops = bench.entry_traffic(jax.jit(lambda x, w: x @ w).lower(x, w).compile())
    assert sum(b for b, _, _ in ops) == 4 * (128 * 64 + 64 * 32 + 128 * 32)
    elementwise = bench.entry_traffic(jax.jit(lambda x: jnp.sin(x) + 1.0).lower(x).compile())
    assert sum(b for b, _, _ in elementwise) == 2 * 4 * 128 * 64  # one fused kernel: read x, write
    replay, rows = jnp.ones((10_000, 8)), jnp.arange(4)
    gather = bench.entry_traffic(jax.jit(lambda replay, rows: replay[rows] * 2.0).lower(replay, rows).compile())
    assert 4 * 4 * 8 <= sum(b for b, _, _ in gather) <= 4 * 4 * 8 * 2 + 64  # not the 320 kB replay


def test_matmul_flops_are_counted_per_call_from_the_stablehlo():
    import jax
    import jax.numpy as jnp

    @jax.jit
    def layer(x, w):  # a nested jit: its own function in the module, called twice below
        return jnp.tanh(x @ w)

    def program(x, w1, w2, batched):
        h = layer(layer(x, w1), w2)
        rare = jax.lax.cond(jnp.sum(x) > 1e9, lambda: layer(h, w2), lambda: h)  # left out
        return rare, jnp.einsum("bij,bjk->bik", batched, batched)

    x, w1, w2 = jnp.ones((8, 3)), jnp.ones((3, 5)), jnp.ones((5, 5))
    batched = jnp.ones((4, 6, 6))
    lowered = jax.jit(program).lower(x, w1, w2, batched)
    expected = 2 * 8 * 5 * 3 + 2 * 8 * 5 * 5 + 2 * (4 * 6 * 6) * 6
    assert bench.matmul_gflop(lowered) * 1e9 == pytest.approx(expected)
    # Below XLA's own count on the CPU, which adds the elementwise ops: 63% of it at the tiny
    # model's widths, 98% for the 5M model's plan and update.
    from gem_mjx.train import make_env, make_train

    cfg = config_lib.validate(config_lib.load(["preset=tiny", "algo=gem", "task=cartpole-balance"]))
    update = bench.lowered_stages(make_train(cfg, make_env(cfg)))[1]
    xla = update.cost_analysis()
    xla = (xla[0] if isinstance(xla, (list, tuple)) else xla)["flops"] / 1e9
    assert 0.5 * xla < bench.matmul_gflop(update) <= xla


def test_shared_latent_gate_q_cuts_the_update_flops():
    from gem_mjx.train import make_env, make_train

    flops = {}
    for shared in ("false", "true"):
        cfg = config_lib.validate(config_lib.load(["preset=tiny", "algo=gem", "task=cartpole-balance",
                                                   f"shared_latent_q={shared}"]))
        flops[shared] = bench.stage_gflops(make_train(cfg, make_env(cfg)))[1]
    assert 0 < flops["true"] < 0.95 * flops["false"], flops


MATRICES = sorted((Path(__file__).resolve().parents[1] / "benchmarks" / "matrices").glob("*.txt"))


@pytest.mark.parametrize("matrix", MATRICES, ids=lambda p: p.name)
def test_every_line_of_the_gpu_benchmark_matrices_is_a_valid_bench_train_command(matrix):
    # A typo in a matrix line costs a device call; catch it here, where it is free.
    lines = [ln for ln in matrix.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert lines
    labels = []
    for line in lines:
        label, envs, args = (part.strip() for part in line.split("|"))
        labels.append(label)
        assert label and all(re.fullmatch(r"[A-Z_]+=\S+", e) for e in envs.split()), line
        cfg, options = cli.bench_train_arguments(args.split())
        assert options["chunks"] >= 1 and cfg.logging.log_every >= cfg.env.num_envs, line
    assert len(set(labels)) == len(labels), f"repeated labels in {matrix.name}"


@pytest.mark.slow
def test_stage_programs_run_each_stage_for_every_seed():
    """benchmarks/stage_times.py and `bench train stages=true` time these programs: each must
    run its stage `calls` times for every seed (the update changes every seed's parameters,
    the physics moves every seed's envs) and keep the stage's shapes."""
    import jax
    import numpy as np

    from gem_mjx.train import make_env, make_train

    cfg = config_lib.validate(config_lib.load(["preset=tiny", "algo=tdmpc2", "task=pendulum-swingup", "seeds=2",
                                               "num_envs=2", "capacity=200"]))
    trainer = make_train(cfg, make_env(cfg))
    seeds = trainer.init(cfg.train.seed).seeds
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    programs = bench.stage_programs(trainer, calls=2)
    assert set(programs) == {"plan", "physics", "update"}
    plans = jax.jit(programs["plan"])(seeds, keys)
    assert plans.shape[0] == 2 and np.all(np.isfinite(plans))
    obs = jax.jit(programs["physics"])(seeds, keys)
    assert obs.shape == seeds.env_state.obs.shape
    assert np.all(np.abs(np.asarray(obs) - np.asarray(seeds.env_state.obs)).reshape(2, -1).max(axis=1) > 0)
    params = jax.jit(programs["update"])(seeds, keys)
    for seed in range(2):
        moved = [np.max(np.abs(np.asarray(a[seed]) - np.asarray(b[seed])))
                 for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(seeds.agent.params))]
        assert max(moved) > 0
    assert bench.time_stage(programs["physics"], seeds, repeats=1, calls=2) > 0
