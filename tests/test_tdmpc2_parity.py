"""TD-MPC2's defaults for its 5M model, one test per item: architecture, SimNorm, zero-initialized
output layers, dropout, two-hot bins, optimizer, gradient clipping, TD target, rho weighting,
running Q scale, policy loss, Polyak target update."""


import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from gem_mjx import agent, losses, math as gm, planner
from gem_mjx.config import Config, ModelConfig, load
from gem_mjx.replay import Batch
from gem_mjx.world_model import WorldModel

OBS, ACT = 67, 21


def shapes(tree):
    return jax.tree.map(lambda x: tuple(x.shape), tree)


@pytest.fixture(scope="module")
def default_shapes():
    model = WorldModel(ModelConfig(), OBS, ACT)
    return shapes(jax.eval_shape(model.init, jax.random.PRNGKey(0)))


def test_default_5m_architecture(default_shapes):
    s = default_shapes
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


def test_latent_is_simnorm_with_groups_of_8():
    model = WorldModel(ModelConfig(latent_dim=32, enc_dim=16, mlp_dim=16), 5, 2)
    params = model.init(jax.random.PRNGKey(0))
    z = model.encode(params, jax.random.normal(jax.random.PRNGKey(1), (3, 5)))
    np.testing.assert_allclose(np.asarray(z).reshape(3, 4, 8).sum(-1), 1.0, atol=1e-5)
    z2 = model.next(params, z, jnp.zeros((3, 2)))
    np.testing.assert_allclose(np.asarray(z2).reshape(3, 4, 8).sum(-1), 1.0, atol=1e-5)


def test_reward_and_q_output_layers_start_at_zero():
    model = WorldModel(ModelConfig(latent_dim=32, enc_dim=16, mlp_dim=16, num_q=3), 5, 2)
    params = model.init(jax.random.PRNGKey(0))
    z = jax.random.uniform(jax.random.PRNGKey(1), (4, 32))
    a = jax.random.uniform(jax.random.PRNGKey(2), (4, 2))
    assert float(jnp.abs(model.reward_logits(params, z, a)).max()) == 0.0
    assert float(jnp.abs(model.q(params, z, a, reduce="logits")).max()) == 0.0
    mean, _ = model.pi(params, z)
    assert float(jnp.abs(mean).max()) > 0  # the policy head is not zero-initialized


def test_dropout_only_in_the_first_q_layer_and_only_when_training():
    cfg = ModelConfig(latent_dim=32, enc_dim=16, mlp_dim=64, num_q=2, dropout=0.5)
    model = WorldModel(cfg, 5, 2)
    params = model.init(jax.random.PRNGKey(0))
    # Give the Q output layer weights so that dropout shows in the logits.
    params["qs"] = jax.tree.map(lambda x: x + 0.1, params["qs"])
    z, a = jnp.ones((4, 32)) / 8, jnp.zeros((4, 2))
    eval_a = model.q(params, z, a, reduce="logits")
    eval_b = model.q(params, z, a, reduce="logits")
    train = model.q(params, z, a, reduce="logits", dropout_key=jax.random.PRNGKey(3))
    np.testing.assert_array_equal(np.asarray(eval_a), np.asarray(eval_b))
    assert not np.allclose(np.asarray(train), np.asarray(eval_a))
    # The Q MLP calls exactly one Dropout module, inside its first NormedLinear.
    from gem_mjx.networks import MLP

    table = MLP((16, 16), 3, None, 0.5).tabulate(
        {"params": jax.random.PRNGKey(0), "dropout": jax.random.PRNGKey(1)}, jnp.ones((2, 4)), True)
    dropout_rows = [line for line in table.splitlines() if "Dropout" in line]
    assert len(dropout_rows) == 1  # of two hidden layers, one has dropout


def test_discrete_regression_defaults():
    c = ModelConfig()
    assert (c.num_bins, c.vmin, c.vmax, c.num_q, c.dropout, c.simnorm_dim) == (101, -10.0, 10.0, 5, 0.01, 8)


def test_optimization_defaults():
    o, r, p = Config().optim, Config().replay, Config().planner
    assert (r.batch_size, p.horizon, o.lr, o.enc_lr_scale, o.grad_clip_norm, o.tau, o.rho) == (256, 3, 3e-4, 0.3, 20.0, 0.01, 0.5)
    assert (o.consistency_coef, o.reward_coef, o.value_coef, o.policy_adam_eps) == (20.0, 0.1, 0.1, 1e-5)
    assert (p.num_samples, p.iterations, p.num_elites, p.num_pi_trajs, p.min_std, p.max_std, p.temperature) == (
        512, 6, 64, 24, 0.05, 2.0, 0.5)
    assert planner.num_iterations(p, 21) == 8 and planner.num_iterations(p, 19) == 6


def test_encoder_learns_at_0_3_of_the_rate_and_policy_adam_eps():
    cfg = load(["algo=tdmpc2", "preset=tiny"])
    model = WorldModel(cfg.model, 5, 2)
    params = model.init(jax.random.PRNGKey(0))
    opt = agent.make_optimizer(cfg)
    grads = jax.tree.map(jnp.ones_like, params)
    updates, _ = opt.update(grads, opt.init(params), params)
    # Adam's first step moves every weight by lr * g / (|g| + eps).
    enc = np.abs(np.asarray(jax.tree.leaves(updates["encoder"])[0])).max()
    dyn = np.abs(np.asarray(jax.tree.leaves(updates["dynamics"])[0])).max()
    np.testing.assert_allclose(enc / dyn, 0.3, rtol=1e-4)
    small = jax.tree.map(lambda g: g * 1e-5, grads)
    updates, _ = opt.update(small, opt.init(params), params)
    pi = np.abs(np.asarray(jax.tree.leaves(updates["policies"])[0])).max()
    dyn = np.abs(np.asarray(jax.tree.leaves(updates["dynamics"])[0])).max()
    np.testing.assert_allclose(pi, cfg.optim.lr * 1e-5 / (1e-5 + 1e-5), rtol=1e-3)  # eps 1e-5
    np.testing.assert_allclose(dyn, cfg.optim.lr * 1e-5 / (1e-5 + 1e-8), rtol=1e-3)  # eps 1e-8


def test_gradients_are_clipped_per_part_at_20():
    grads = {"encoder": {"w": jnp.full(4, 30.0)}, "dynamics": {"w": jnp.zeros(4)}, "reward_head": {"w": jnp.zeros(1)},
             "qs": {"w": jnp.zeros(1)}, "policies": {"w": jnp.full((1, 4), 3.0)}}
    clipped, wm_norm, pi_norms = agent.clip_by_part(grads, 20.0)
    assert float(wm_norm) == pytest.approx(60.0) and float(pi_norms[0]) == pytest.approx(6.0)
    assert float(optax.tree.norm({k: v for k, v in clipped.items() if k != "policies"})) == pytest.approx(20.0, rel=1e-5)
    np.testing.assert_allclose(np.asarray(clipped["policies"]["w"]), 3.0)


def _tiny(num_q=2):
    cfg = load(["algo=tdmpc2", "preset=tiny", f"num_q={num_q}", "horizon=3"])
    return cfg, agent.model_for(cfg, 5, 2)


def test_td_target_is_min_of_two_target_heads_without_bootstrap_through_termination():
    cfg, model = _tiny(num_q=2)
    params = model.init(jax.random.PRNGKey(0))
    target = jax.tree.map(lambda x: x + 0.05 * jax.random.normal(jax.random.PRNGKey(5), x.shape), params["qs"])
    z = jax.random.uniform(jax.random.PRNGKey(1), (6, cfg.model.latent_dim))
    reward = jnp.arange(6.0)
    terminated = jnp.array([False, True, False, True, False, False])
    key = jax.random.PRNGKey(2)
    # TD-MPC2 is the case with one policy and no prior: the soft target with a zero log-ratio.
    td = losses.td_targets(model, params, target, z, reward, terminated, key, 0.99, kl_weight=1.0)[0]
    key_pi, _ = jax.random.split(key)
    action = model.sample_pi(params, z, jax.random.split(key_pi, 1)[0]).action
    logits = model.q(params, z, action, reduce="logits", target=target)[0]
    q = np.asarray(gm.two_hot_inv(logits, cfg.model.num_bins, cfg.model.vmin, cfg.model.vmax)).min(0)
    expected = np.arange(6.0) + 0.99 * (1 - np.asarray(terminated)) * q
    np.testing.assert_allclose(np.asarray(td), expected, rtol=1e-5, atol=1e-6)


def test_q_avg_and_min_use_two_distinct_heads():
    cfg, model = _tiny(num_q=5)
    params = model.init(jax.random.PRNGKey(0))
    params["qs"] = jax.tree.map(lambda x: x + 0.1 * jax.random.normal(jax.random.PRNGKey(7), x.shape), params["qs"])
    z = jax.random.uniform(jax.random.PRNGKey(1), (1, cfg.model.latent_dim))
    a = jnp.zeros((1, 2))
    logits = model.q(params, z, a, reduce="logits")[0]
    heads = np.asarray(gm.two_hot_inv(logits, cfg.model.num_bins, cfg.model.vmin, cfg.model.vmax))[:, 0]
    pairs = [(i, j) for i in range(5) for j in range(5) if i < j]
    q_both = jax.jit(lambda k: (model.q(params, z, a, k, "avg")[0], model.q(params, z, a, k, "min")[0]))
    for seed in range(10):
        avg, low = (float(v[0]) for v in q_both(jax.random.PRNGKey(seed)))
        match = [(i, j) for i, j in pairs if abs((heads[i] + heads[j]) / 2 - avg) < 1e-5 and abs(min(heads[i], heads[j]) - low) < 1e-5]
        assert match, (avg, low, heads)


def _batch(cfg, mask):
    h, b = cfg.planner.horizon, 8
    key = jax.random.PRNGKey(3)
    k1, k2, k3 = jax.random.split(key, 3)
    return Batch(
        obs=jax.random.normal(k1, (h + 1, b, 5)), action=jax.random.uniform(k2, (h, b, 2), minval=-1, maxval=1),
        reward=jax.random.normal(k3, (h, b)), terminated=jnp.zeros((h, b), bool),
        plan_mean=jnp.zeros((h, b, 2)), plan_std=jnp.ones((h, b, 2)), planned=jnp.ones((h, b), bool), mask=mask,
        env=jnp.zeros(b, jnp.int32), start=jnp.zeros(b, jnp.int32),
    )


def test_world_model_loss_weights_steps_by_rho_t_and_ignores_masked_steps():
    cfg, model = _tiny()
    params = model.init(jax.random.PRNGKey(0))
    h = cfg.planner.horizon
    full = _batch(cfg, jnp.ones((h, 8)))
    state = agent.init_agent(jax.random.PRNGKey(0), model, cfg).replace(params=params, target_qs=params["qs"])
    wm_loss = jax.jit(lambda p, b: agent.world_model_loss(model, p, state, b, jax.random.PRNGKey(4), cfg, 0.99))
    _, (_, m_full) = wm_loss(params, full)
    # Masking step 2 of every sample removes exactly its rho^2-weighted consistency term.
    masked = full.replace(mask=full.mask.at[2].set(0.0))
    _, (zs, m_masked) = wm_loss(params, masked)
    next_z = model.encode(params, full.obs[1:])
    z = model.encode(params, full.obs[0])
    terms = []
    for t in range(h):
        z = model.next(params, z, full.action[t])
        terms.append(float(jnp.mean((z - next_z[t]) ** 2)))
    rho = cfg.optim.rho
    assert float(m_full["loss/consistency"]) == pytest.approx(sum(rho**t * terms[t] for t in range(h)) / h, rel=1e-5)
    assert float(m_masked["loss/consistency"]) == pytest.approx(sum(rho**t * terms[t] for t in range(2)) / h, rel=1e-5)
    assert zs.shape == (h + 1, 8, cfg.model.latent_dim)


def test_running_scale_is_5_95_percentile_range_clamped_at_1_lerped_by_tau():
    q = jnp.asarray(np.random.default_rng(0).normal(scale=10, size=256), jnp.float32)
    new = losses.update_scale(jnp.float32(1.0), q, 0.01)
    spread = np.percentile(np.asarray(q), 95) - np.percentile(np.asarray(q), 5)
    assert float(new) == pytest.approx(1.0 + 0.01 * (spread - 1.0), rel=1e-5)
    assert float(losses.update_scale(jnp.float32(1.0), q * 1e-3, 0.01)) == pytest.approx(1.0)


def test_policy_loss_is_entropy_regularized_scaled_q_and_leaves_q_untouched():
    cfg, model = _tiny()
    params = model.init(jax.random.PRNGKey(0))
    zs = jax.random.uniform(jax.random.PRNGKey(1), (cfg.planner.horizon + 1, 8, cfg.model.latent_dim))
    batch = _batch(cfg, jnp.ones((cfg.planner.horizon, 8)))
    scales = {"scale": jnp.float32(1.0), "kl_scale": jnp.float32(1.0)}
    grads = jax.jit(jax.grad(
        lambda p: agent.policy_losses(model, p, zs, batch, scales, jax.random.PRNGKey(2), cfg)[0]))(params)
    for name in ("encoder", "dynamics", "reward_head", "qs"):
        assert all(float(jnp.abs(g).max()) == 0.0 for g in jax.tree.leaves(grads[name])), name
    assert any(float(jnp.abs(g).max()) > 0 for g in jax.tree.leaves(grads["policies"]))
    # scaled entropy = -A * pre-squash Gaussian log-prob (TD-MPC2's entropy_scale identity)
    sample = model.sample_pi(params, zs[0], jax.random.PRNGKey(9))
    eps = (jnp.arctanh(jnp.clip(sample.action, -0.999999, 0.999999)) - sample.gaussian_mean) / jnp.exp(sample.log_std)
    expected = -2 * gm.gaussian_logprob(eps, sample.log_std)
    np.testing.assert_allclose(np.asarray(sample.scaled_entropy), np.asarray(expected), rtol=2e-3, atol=2e-3)


def test_polyak_target_update_with_tau():
    cfg, model = _tiny()
    state = agent.init_agent(jax.random.PRNGKey(0), model, cfg)
    batch = _batch(cfg, jnp.ones((cfg.planner.horizon, 8)))
    new, metrics = jax.jit(lambda s, b: agent.update(s, b, jax.random.PRNGKey(1), model, cfg, 0.99))(state, batch)
    tau = cfg.optim.tau
    for t_old, t_new, p_new in zip(jax.tree.leaves(state.target_qs), jax.tree.leaves(new.target_qs),
                                   jax.tree.leaves(new.params["qs"])):
        np.testing.assert_allclose(np.asarray(t_new), (1 - tau) * np.asarray(t_old) + tau * np.asarray(p_new), rtol=1e-5, atol=1e-7)
    assert int(new.updates) == 1 and all(np.isfinite(float(v)) for v in metrics.values())


def test_q_rejects_an_unknown_reduction_and_a_missing_key():
    cfg, model = _tiny()
    params = model.init(jax.random.PRNGKey(0))
    z, a = jnp.zeros((1, cfg.model.latent_dim)), jnp.zeros((1, 2))
    with pytest.raises(ValueError, match="unknown Q reduction 'median'; valid: logits, pair, min, avg"):
        model.q(params, z, a, jax.random.PRNGKey(1), "median")
    with pytest.raises(ValueError, match="needs a key"):
        model.q(params, z, a, reduce="min")
