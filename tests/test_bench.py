"""What the performance work relies on: the gates' shared-latent Q equals the plain Q, bf16
matmuls change only the matmul, and the kernel count read from compiled HLO follows the
program."""

import dataclasses
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gem_mjx import acting, agent, cli
from gem_mjx import config as config_lib
from gem_mjx.host import bench


def _models():
    cfg = config_lib.validate(config_lib.load(["preset=tiny"]))
    bf16 = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, matmul_dtype="bfloat16"))
    return agent.model_for(cfg, 7, 3), agent.model_for(bf16, 7, 3)


@pytest.mark.slow  # compiles a full rollout or a train chunk
def test_bf16_matmuls_keep_float32_parameters_and_outputs_close_to_float32():
    m32, m16 = _models()
    params = m32.init(jax.random.PRNGKey(0))
    assert jax.tree.structure(m16.init(jax.random.PRNGKey(0))) == jax.tree.structure(params)
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(m16.init(jax.random.PRNGKey(0))))
    # non-zero Q and reward outputs: their output layers start at zero
    params = jax.tree.map(lambda x: x + 0.05 * jax.random.normal(jax.random.PRNGKey(3), x.shape), params)
    obs = jax.random.normal(jax.random.PRNGKey(1), (32, 7))
    a = jax.random.uniform(jax.random.PRNGKey(2), (32, 3), minval=-1, maxval=1)
    for name, f in (("encode", lambda m: m.encode(params, obs)),
                    ("next", lambda m: m.next(params, m.encode(params, obs), a)),
                    ("q", lambda m: m.q(params, m.encode(params, obs), a, reduce="logits")),
                    ("reward", lambda m: m.reward(params, m.encode(params, obs), a))):
        ref, low = np.asarray(f(m32)), f(m16)
        assert low.dtype == jnp.float32, name
        err = np.max(np.abs(np.asarray(low) - ref)) / (np.max(np.abs(ref)) + 1e-9)
        assert 0 < err < 0.03, (name, err)  # bf16 has an 8-bit mantissa: ~0.4% per product
    text = jax.jit(lambda o: m16.encode(params, o)).lower(obs).as_text()
    assert "bf16" in text and "dot_general" in text


def test_matmul_dtype_is_validated():
    with pytest.raises(config_lib.ConfigError, match="model.matmul_dtype must be float32 or bfloat16, got 'float16'"):
        config_lib.validate(config_lib.load(["preset=tiny", "matmul_dtype=float16"]))


def test_kernel_count_follows_the_program():
    few, many = bench.count_kernels(bench.dot_chain(2)[0]), bench.count_kernels(bench.dot_chain(12)[0])
    assert 2 <= few < many
    assert many - few >= 10  # one more kernel per dependent matmul


@pytest.mark.parametrize("dtype, tol", [("float32", 1e-5), ("bfloat16", 3e-2)])
def test_q_at_many_actions_per_latent_equals_q_at_broadcast_latents(dtype, tol):
    cfg = config_lib.validate(config_lib.load(["preset=tiny", "algo=gem", f"matmul_dtype={dtype}"]))
    model = agent.model_for(cfg, 5, 3)
    params = model.init(jax.random.PRNGKey(0))
    params = jax.tree.map(lambda x: x + 0.1 * jax.random.normal(jax.random.PRNGKey(5), x.shape), params)
    z = jax.random.normal(jax.random.PRNGKey(1), (2, 6, 16))  # [T, B, L]
    a = jax.random.uniform(jax.random.PRNGKey(2), (2, 4, 2, 6, 3), minval=-1, maxval=1)  # [G, N, T, B, A]
    key = jax.random.PRNGKey(3)
    fast = model.q(params, z, a, key, "pair", roles=("s", "bc"), share_latent=True)
    reference = model.q(params, jnp.broadcast_to(z, (4,) + z.shape), a, key, "pair", roles=("s", "bc"))
    assert fast.shape == reference.shape == (2, 2, 4, 2, 6)
    scale = float(jnp.max(jnp.abs(reference)))
    assert scale > 0.5
    np.testing.assert_allclose(np.asarray(fast), np.asarray(reference), atol=tol * scale)
    one_role = model.q(params, z, a[1:], key, "pair", roles=("bc",), share_latent=True)
    np.testing.assert_allclose(np.asarray(one_role[0]), np.asarray(fast[1]), atol=1e-6 * scale)


def test_plan_matmul_dtype_changes_planning_only():
    cfg = config_lib.validate(config_lib.load(["preset=tiny", "algo=gem", "plan_matmul_dtype=bfloat16"]))
    model = agent.model_for(cfg, 5, 3)
    state = agent.init_agent(jax.random.PRNGKey(0), model, cfg)
    obs, key = jnp.zeros((2, 5)), jax.random.PRNGKey(1)
    means = jnp.zeros((2, 2, cfg.planner.horizon, 3))
    act = jax.jit(lambda s, o: acting.act(s, o, means, jnp.ones(2, bool), key, model, cfg, 0.99).action)
    assert "bf16" in act.lower(state, obs).as_text()
    from gem_mjx import replay

    batch = jax.eval_shape(lambda: replay.sample(replay.init_replay(2, 20, 5, 3), key, 4, cfg.planner.horizon))
    update = jax.jit(lambda s, b: agent.update(s, b, key, model, cfg, 0.99)[0])
    assert "bf16" not in update.lower(state, batch).as_text()
    with pytest.raises(config_lib.ConfigError, match="planner.plan_matmul_dtype must be none, float32 or bfloat16"):
        config_lib.validate(config_lib.load(["preset=tiny", "plan_matmul_dtype=int8"]))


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
