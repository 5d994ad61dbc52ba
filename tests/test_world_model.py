"""The world model (world_model.py, networks.py): TD-MPC2's 5M architecture, SimNorm latents,
zero-initialized reward and Q outputs, dropout in the first Q layer only, the Q reductions,
the termination head, the shared-latent Q of the gates and bf16 matmuls."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from gem_mjx import agent
from gem_mjx import config as config_lib
from gem_mjx import math as gm
from gem_mjx.config import ModelConfig, load
from gem_mjx.world_model import WorldModel
from helpers.references import tiny_tdmpc2

OBS, ACT = 67, 21  # humanoid's sizes


def shapes(tree):
    return jax.tree.map(lambda x: tuple(x.shape), tree)


def test_default_5m_architecture():
    s = shapes(jax.eval_shape(WorldModel(ModelConfig(), OBS, ACT).init, jax.random.PRNGKey(0)))
    # encoder [256] -> 512 with SimNorm(8)
    assert s["encoder"]["hidden_0"]["linear"]["kernel"] == (OBS, 256)
    assert s["encoder"]["out"]["linear"]["kernel"] == (256, 512)
    # dynamics / reward: [512, 512] hidden layers
    for name, out in (("dynamics", None), ("reward_head", 101)):
        assert s[name]["hidden_0"]["linear"]["kernel"] == (512 + ACT, 512)
        assert s[name]["hidden_1"]["linear"]["kernel"] == (512, 512)
        if out is not None:
            assert s[name]["out"]["kernel"] == (512, out)
    assert s["dynamics"]["out"]["linear"]["kernel"] == (512, 512)
    # the policy: a stack of one, [512, 512] -> mean and log std
    pi = s["policies"]["members"]
    assert pi["hidden_0"]["linear"]["kernel"] == (1, 512, 512) and pi["out"]["kernel"] == (1, 512, 2 * ACT)
    # 5 Q heads, each [512, 512] -> 101 bins
    q = s["qs"]["members"]
    assert q["hidden_0"]["linear"]["kernel"] == (5, 512 + ACT, 512)
    assert q["out"]["kernel"] == (5, 512, 101)
    total = sum(np.prod(x) for x in jax.tree.leaves(s, is_leaf=lambda x: isinstance(x, tuple)))
    assert 4.5e6 < total < 5.5e6


def test_discrete_regression_defaults():
    c = ModelConfig()
    assert (c.num_bins, c.vmin, c.vmax, c.num_q, c.dropout, c.simnorm_dim) == (101, -10.0, 10.0, 5, 0.01, 8)


def test_latent_is_simnorm_with_groups_of_8():
    model = WorldModel(ModelConfig(latent_dim=32, enc_dim=16, mlp_dim=16), 5, 2)

    @jax.jit
    def latents(key):
        params = model.init(key)
        z = model.encode(params, jax.random.normal(jax.random.PRNGKey(1), (3, 5)))
        return z, model.next(params, z, jnp.zeros((3, 2)))

    for z in latents(jax.random.PRNGKey(0)):
        np.testing.assert_allclose(np.asarray(z).reshape(3, 4, 8).sum(-1), 1.0, atol=1e-5)


def test_reward_and_q_output_layers_start_at_zero():
    model = WorldModel(ModelConfig(latent_dim=32, enc_dim=16, mlp_dim=16, num_q=3), 5, 2)

    @jax.jit
    def outputs(key):
        params = model.init(key)
        z = jax.random.uniform(jax.random.PRNGKey(1), (4, 32))
        a = jax.random.uniform(jax.random.PRNGKey(2), (4, 2))
        return model.reward_logits(params, z, a), model.q(params, z, a, reduce="logits"), model.pi(params, z)[0]

    reward, q, mean = outputs(jax.random.PRNGKey(0))
    assert float(jnp.abs(reward).max()) == 0.0 and float(jnp.abs(q).max()) == 0.0
    assert float(jnp.abs(mean).max()) > 0  # the policy head is not zero-initialized


def test_dropout_only_in_the_first_q_layer_and_only_when_training():
    cfg = ModelConfig(latent_dim=32, enc_dim=16, mlp_dim=64, num_q=2, dropout=0.5)
    model = WorldModel(cfg, 5, 2)
    params = jax.jit(model.init)(jax.random.PRNGKey(0))
    # Give the Q output layer weights so that dropout shows in the logits.
    params["qs"] = jax.tree.map(lambda x: x + 0.1, params["qs"])
    z, a = jnp.ones((4, 32)) / 8, jnp.zeros((4, 2))
    q = jax.jit(lambda p, key: model.q(p, z, a, reduce="logits", dropout_key=key))
    q_eval = jax.jit(lambda p: model.q(p, z, a, reduce="logits"))
    np.testing.assert_array_equal(np.asarray(q_eval(params)), np.asarray(q_eval(params)))
    assert not np.allclose(np.asarray(q(params, jax.random.PRNGKey(3))), np.asarray(q_eval(params)))
    # The Q MLP calls exactly one Dropout module, inside its first NormedLinear.
    from gem_mjx.networks import MLP

    table = MLP((16, 16), 3, None, 0.5).tabulate(
        {"params": jax.random.PRNGKey(0), "dropout": jax.random.PRNGKey(1)}, jnp.ones((2, 4)), True)
    dropout_rows = [line for line in table.splitlines() if "Dropout" in line]
    assert len(dropout_rows) == 1  # of two hidden layers, one has dropout


def test_q_avg_and_min_use_two_distinct_heads():
    cfg, model = tiny_tdmpc2(num_q=5)
    params = jax.jit(model.init)(jax.random.PRNGKey(0))
    params["qs"] = jax.tree.map(lambda x: x + 0.1 * jax.random.normal(jax.random.PRNGKey(7), x.shape), params["qs"])
    z = jax.random.uniform(jax.random.PRNGKey(1), (1, cfg.model.latent_dim))
    a = jnp.zeros((1, 2))
    logits = jax.jit(lambda p: model.q(p, z, a, reduce="logits")[0])(params)
    heads = np.asarray(gm.two_hot_inv(logits, cfg.model.num_bins, cfg.model.vmin, cfg.model.vmax))[:, 0]
    pairs = [(i, j) for i in range(5) for j in range(5) if i < j]
    q_both = jax.jit(lambda k: (model.q(params, z, a, k, "avg")[0], model.q(params, z, a, k, "min")[0]))
    for seed in range(10):
        avg, low = (float(v[0]) for v in q_both(jax.random.PRNGKey(seed)))
        match = [(i, j) for i, j in pairs if abs((heads[i] + heads[j]) / 2 - avg) < 1e-5 and abs(min(heads[i], heads[j]) - low) < 1e-5]
        assert match, (avg, low, heads)


def test_q_rejects_an_unknown_reduction_and_a_missing_key():
    cfg, model = tiny_tdmpc2()
    params = jax.eval_shape(model.init, jax.random.PRNGKey(0))  # the checks run before any computation
    z, a = jnp.zeros((1, cfg.model.latent_dim)), jnp.zeros((1, 2))
    with pytest.raises(ValueError, match="unknown Q reduction 'median'; valid: logits, pair, min, avg"):
        model.q(params, z, a, jax.random.PRNGKey(1), "median")
    with pytest.raises(ValueError, match="needs a key"):
        model.q(params, z, a, reduce="min")


@pytest.mark.parametrize("dtype, tol", [("float32", 1e-5), ("bfloat16", 3e-2)])
def test_q_at_many_actions_per_latent_equals_q_at_broadcast_latents(dtype, tol):
    """The gates' Q at 1 + N actions per latent (share_latent) is the plain Q at broadcast latents."""
    cfg = config_lib.validate(config_lib.load(["preset=tiny", "algo=gem", f"matmul_dtype={dtype}"]))
    model = agent.model_for(cfg, 5, 3)
    params = jax.jit(model.init)(jax.random.PRNGKey(0))
    params = jax.tree.map(lambda x: x + 0.1 * jax.random.normal(jax.random.PRNGKey(5), x.shape), params)
    z = jax.random.normal(jax.random.PRNGKey(1), (2, 6, 16))  # [T, B, L]
    a = jax.random.uniform(jax.random.PRNGKey(2), (2, 4, 2, 6, 3), minval=-1, maxval=1)  # [G, N, T, B, A]
    key = jax.random.PRNGKey(3)

    @jax.jit
    def both(params):
        fast = model.q(params, z, a, key, "pair", roles=("s", "bc"), share_latent=True)
        reference = model.q(params, jnp.broadcast_to(z, (4,) + z.shape), a, key, "pair", roles=("s", "bc"))
        one_role = model.q(params, z, a[1:], key, "pair", roles=("bc",), share_latent=True)
        return fast, reference, one_role

    fast, reference, one_role = both(params)
    assert fast.shape == reference.shape == (2, 2, 4, 2, 6)
    scale = float(jnp.max(jnp.abs(reference)))
    assert scale > 0.5
    np.testing.assert_allclose(np.asarray(fast), np.asarray(reference), atol=tol * scale)
    np.testing.assert_allclose(np.asarray(one_role[0]), np.asarray(fast[1]), atol=1e-6 * scale)


@pytest.mark.slow  # compiles the four networks twice
def test_bf16_matmuls_keep_float32_parameters_and_outputs_close_to_float32():
    cfg = config_lib.validate(config_lib.load(["preset=tiny"]))
    bf16 = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, matmul_dtype="bfloat16"))
    m32, m16 = agent.model_for(cfg, 7, 3), agent.model_for(bf16, 7, 3)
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


def test_termination_head_is_on_for_tasks_that_can_end_early():
    h1 = envs.make("h1hand-stand")
    cartpole = envs.make("cartpole-swingup")
    assert h1.can_terminate and envs.wrap_for_training(h1, 2).can_terminate
    assert not cartpole.can_terminate and not envs.make("humanoid-walk").can_terminate
    cfg = load(["algo=gem"])
    assert agent.model_for(cfg, 5, 3, can_terminate=True).termination
    assert not agent.model_for(cfg, 5, 3, can_terminate=False).termination
    assert not agent.model_for(load(["model.termination=false"]), 5, 3, can_terminate=True).termination
    params = jax.eval_shape(agent.model_for(cfg, 5, 3, can_terminate=True).init, jax.random.PRNGKey(0))
    assert "termination_head" in params


def test_pi_s_log_std_floor_applies_to_pi_s_alone():
    base = load(["algo=gem", "preset=cpu"])
    floored = load(["algo=gem", "preset=cpu", "model.pi_s_log_std_min=0.0"])
    shared, own = (agent.model_for(c, 5, 3, can_terminate=False) for c in (base, floored))
    assert own.policy_roles == ("s", "reg", "bc")
    params = shared.init(jax.random.PRNGKey(0))
    z = jax.random.normal(jax.random.PRNGKey(1), (64, base.model.latent_dim)) * 30.0  # drives tanh to both ends
    mean_shared, log_std_shared = shared.pi(params, z)
    mean_own, log_std_own = own.pi(params, z)
    np.testing.assert_array_equal(mean_own, mean_shared)
    s, reg, bc = (own.policy_index(r) for r in ("s", "reg", "bc"))
    np.testing.assert_array_equal(log_std_own[reg], log_std_shared[reg])
    np.testing.assert_array_equal(log_std_own[bc], log_std_shared[bc])
    # pi_s: the same raw output mapped into [0, 1] instead of [-3, 1].
    raw = np.arctanh(np.clip(2.0 * (np.asarray(log_std_shared[s], np.float64) + 3.0) / 4.0 - 1.0, -1 + 1e-6, 1 - 1e-6))
    expected = 0.0 + 0.5 * (1.0 - 0.0) * (np.tanh(raw) + 1.0)
    np.testing.assert_allclose(log_std_own[s], expected, atol=2e-5)
    assert float(jnp.min(log_std_own[s])) >= 0.0 and float(jnp.min(log_std_shared[s])) < 0.0
    # A traced role index (the acting branch inside a vmap) gathers the same floors.
    picked = jax.jit(lambda i: own.pi(params, z, i)[1])(jnp.array([s, bc]))
    np.testing.assert_allclose(picked[0], log_std_own[s], atol=1e-6)
    np.testing.assert_allclose(picked[1], log_std_own[bc], atol=1e-6)
    with pytest.raises(config_lib.ConfigError, match="pi_s_log_std_min"):
        config_lib.validate(load(["algo=gem", "model.pi_s_log_std_min=1.5"]))
