"""GEM-MPC's equations on a tiny real model, against direct float64 references.

MPPI update (eq:mppi_update), trajectory evaluation (eq:alg_evaluation), the regularized
soft TD target of Q_s (eq:pompc_regQ_update), both gates as used inside the update
(eq:bc_gating, eq:reg_gating), the planner-to-pre-squash map of the KLs, branch selection,
and lazy reanalyze's write-back into the replay buffer.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gem_mjx import acting, agent, gating, losses, planner, reanalyze, replay
from gem_mjx import math as gm
from gem_mjx.config import PlannerConfig, load

OBS, A = 5, 3
RNG = np.random.default_rng(3)


@pytest.fixture(scope="module")
def gem():
    cfg = load(["algo=gem", "preset=tiny"])
    model = agent.model_for(cfg, OBS, A)
    state = agent.init_agent(jax.random.PRNGKey(0), model, cfg)
    # Random, non-zero Q and reward heads (their last layers start at zero).
    params = jax.tree.map(lambda x: x + 0.3 * jax.random.normal(jax.random.PRNGKey(x.size), x.shape), state.params)
    return cfg, model, state.replace(params=params, target_qs=params["qs"])


def np_two_hot_inv(logits, cfg):
    logits = np.asarray(logits, np.float64)
    p = np.exp(logits - logits.max(-1, keepdims=True))
    p /= p.sum(-1, keepdims=True)
    x = (p * np.linspace(cfg.vmin, cfg.vmax, cfg.num_bins)).sum(-1)
    return np.sign(x) * (np.exp(np.abs(x)) - 1)


def np_heads(model, params, z, a, heads, role, qs=None):
    """Q of the given heads of ensemble ``role``, from all heads' logits: float64[2, ...]."""
    logits = model.q(params, z, a, reduce="logits", roles=(role,), target=qs)[0]  # [num_q, ..., bins]
    return np_two_hot_inv(np.asarray(logits)[np.asarray(heads)], model.cfg)


def dist(model, params, z, role):
    """Pre-squash (mean, log_std) of policy ``role``."""
    mean, log_std = model.pi(params, z, (role,))
    return mean[0], log_std[0]


# ----------------------------------------------------------------------------- eq:mppi_update


def test_mppi_refit_matches_a_float64_reference():
    cfg = PlannerConfig(num_elites=7, temperature=0.5, min_std=0.05, max_std=2.0)
    actions = RNG.uniform(-1, 1, size=(3, 20, A))
    value = RNG.normal(size=20) * 3
    mean, std, elite_actions, elite_value, score = planner.mppi_refit(
        jnp.asarray(actions, jnp.float32), jnp.asarray(value, jnp.float32), cfg)
    order = np.argsort(-value)[:7]
    w = np.exp(0.5 * (value[order] - value[order].max()))
    w /= w.sum()
    elites = actions[:, order]
    want_mean = (w[None, :, None] * elites).sum(1)
    # eq:mppi_update as written: the old mean plus the weighted deviations of the elites.
    old = RNG.uniform(-1, 1, size=(3, A))
    np.testing.assert_allclose(old + (w[None, :, None] * (elites - old[:, None])).sum(1), want_mean, atol=1e-12)
    want_std = np.clip(np.sqrt((w[None, :, None] * (elites - want_mean[:, None]) ** 2).sum(1)), 0.05, 2.0)
    np.testing.assert_allclose(np.asarray(mean), want_mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(std), want_std, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(elite_value), value[order], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(score), w, rtol=1e-5)


# ----------------------------------------------------------------------------- eq:alg_evaluation


def test_trajectory_value_bootstraps_with_the_mean_of_both_sampling_policies_q(gem):
    cfg, model, state = gem
    params = state.params
    z0 = model.encode(params, jnp.asarray(RNG.normal(size=(6, OBS)), jnp.float32))
    actions = jnp.asarray(RNG.uniform(-1, 1, size=(cfg.planner.horizon, 6, A)), jnp.float32)
    key = jax.random.PRNGKey(11)
    blm = acting.branched_latent_model(model, params)
    got = planner.estimate_value(blm, z0, actions, 0.9, key)

    # Direct: discounted model rewards, then gamma^H / 2 (Q_s(z_H, a ~ pi_s) + Q_bc(z_H, a ~ pi_bc)),
    # each Q the mean of the same 2 random heads.
    z, ret = z0, np.zeros(6)
    for t in range(cfg.planner.horizon):
        ret += 0.9**t * np_two_hot_inv(model.reward_logits(params, z, actions[t]), model.cfg)
        z = model.next(params, z, actions[t])
    key_s, key_bc, key_q = jax.random.split(key, 3)
    a_s = model.sample(*dist(model, params, z, "s"), key_s).action
    a_bc = model.sample(*dist(model, params, z, "bc"), key_bc).action
    heads = jax.random.choice(key_q, model.cfg.num_q, (2,), replace=False)
    q_s = np_heads(model, params, z, a_s, heads, "s").mean(0)
    q_bc = np_heads(model, params, z, a_bc, heads, "bc").mean(0)
    want = ret + 0.9 ** cfg.planner.horizon * 0.5 * (q_s + q_bc)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-5)


def test_plan_acts_with_the_better_branch_and_returns_its_distribution(gem):
    cfg, model, state = gem
    z = model.encode(state.params, jnp.asarray(RNG.normal(size=(8, OBS)), jnp.float32))
    init = jnp.zeros((8, 2, cfg.planner.horizon, A))
    result = jax.jit(lambda k: acting.plan_latents(state, z, init, k, model, cfg, 0.9))(jax.random.PRNGKey(2))
    values = np.asarray(result.branch_values)
    selected = np.asarray(result.selected)
    np.testing.assert_array_equal(selected, values.argmax(1))
    rows = np.arange(8)
    np.testing.assert_allclose(np.asarray(result.mean), np.asarray(result.branch_means)[rows, selected])
    np.testing.assert_allclose(np.asarray(result.value), values[rows, selected])
    assert (np.asarray(result.std) >= cfg.planner.min_std - 1e-6).all()


# ----------------------------------------------------------------------------- eq:pompc_regQ_update


def test_soft_td_targets_match_a_float64_reference(gem):
    cfg, model, state = gem
    params = state.params
    next_z = model.encode(params, jnp.asarray(RNG.normal(size=(2, 4, OBS)), jnp.float32))
    reward = jnp.asarray(RNG.normal(size=(2, 4)), jnp.float32)
    terminated = jnp.asarray(RNG.uniform(size=(2, 4)) < 0.3)
    key = jax.random.PRNGKey(4)
    got = np.asarray(losses.td_targets(model, params, state.target_qs, next_z, reward, terminated, key, 0.95,
                                       agent.kl_weight(cfg, A)))

    key_pi, key_q = jax.random.split(key)
    k_s, k_bc = jax.random.split(key_pi, 2)
    heads = jax.random.choice(key_q, model.cfg.num_q, (2,), replace=False)
    mean_s, log_std_s = (np.asarray(x, np.float64) for x in dist(model, params, next_z, "s"))
    mean_r, log_std_r = (np.asarray(x, np.float64) for x in dist(model, params, next_z, "reg"))
    s = model.sample(*dist(model, params, next_z, "s"), k_s)
    u = np.asarray(s.gaussian_sample, np.float64)

    def log_normal(x, m, ls):
        return (-0.5 * ((x - m) / np.exp(ls)) ** 2 - ls - 0.5 * np.log(2 * np.pi)).sum(-1)

    # The tanh Jacobian is the same for both policies at the same squashed action: it cancels.
    log_ratio = log_normal(u, mean_s, log_std_s) - log_normal(u, mean_r, log_std_r)
    q_s = np_heads(model, params, next_z, s.action, heads, "s", qs=state.target_qs).min(0)
    not_done = 1.0 - np.asarray(terminated, np.float64)
    # lambda per action dimension, in reward units: kl_coef / A on the summed log-ratio.
    want_s = np.asarray(reward) + 0.95 * not_done * (q_s - cfg.agent.kl_coef / A * log_ratio)
    a_bc = model.sample(*dist(model, params, next_z, "bc"), k_bc).action
    q_bc = np_heads(model, params, next_z, a_bc, heads, "bc", qs=state.target_qs).min(0)
    want_bc = np.asarray(reward) + 0.95 * not_done * q_bc
    np.testing.assert_allclose(got[0], want_s, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(got[1], want_bc, rtol=1e-4, atol=1e-4)


# ----------------------------------------------------------------------------- gates in the update


@pytest.mark.parametrize("role,large", [("bc", False), ("s", True)])
def test_gate_of_the_update_matches_a_float64_reference(gem, role, large):
    cfg, model, state = gem
    params = state.params
    z = model.encode(params, jnp.asarray(RNG.normal(size=(2, 16, OBS)), jnp.float32))
    planner_action = jnp.asarray(RNG.uniform(-1, 1, size=(2, 16, A)), jnp.float32)
    mean, log_std = dist(model, params, z, "bc" if role == "bc" else "reg")
    key, num = jax.random.PRNGKey(9), 6

    key_sample, key_q = jax.random.split(key)
    eps = np.asarray(jax.random.normal(key_sample, (num,) + mean.shape), np.float64)
    samples = np.tanh(np.asarray(mean, np.float64) + np.exp(np.asarray(log_std, np.float64)) * eps)
    heads = jax.random.choice(key_q, model.cfg.num_q, (2,), replace=False)
    q_p = np_heads(model, params, z, planner_action, heads, role).mean(0)
    q_i = np.stack([np_heads(model, params, z, jnp.asarray(samples[i], jnp.float32), heads, role).mean(0)
                    for i in range(num)])
    # large: Q / lam reaches 400, where exp overflows float32 (max about e^88) but not float64.
    lam = np.abs(np.concatenate([q_i.ravel(), q_p.ravel()])).max() / 400 if large else 2.0
    with np.errstate(over="raise"):
        lhs = np.mean(np.exp(q_i / lam), axis=0)
        rhs = np.exp(q_p / lam)
    want = lhs <= rhs
    got = np.asarray(gating.passes(model, params, z, planner_action, mean, log_std, role, gating.Gate(num, float(lam)),
                                   key))
    margin = np.abs(np.log(lhs) - np.log(rhs))
    decided = margin > 1e-3 * max(1.0, float(np.abs(q_p).max() / lam))  # float32 vs float64: leave ties out
    assert decided.mean() > 0.9
    np.testing.assert_array_equal(got[decided], want[decided])
    if large:
        assert np.abs(q_i / lam).max() > 88
    assert 0 < want.mean() < 1


# ----------------------------------------------------------------------------- KLs to stored plans


def np_plan_to_presquash(mean, std, low, high):
    """float64 reference: atanh of the clipped mean; the half-width of [mean - std, mean + std]
    (ends clipped to +-0.999) through atanh, its log clipped to [low, high]."""
    clip = lambda x: np.clip(x, -0.999, 0.999)  # noqa: E731
    half = 0.5 * (np.arctanh(clip(mean + std)) - np.arctanh(clip(mean - std)))
    return np.arctanh(clip(mean)), np.clip(np.log(half), low, high)


def test_stored_plans_map_to_pre_squash_space_by_atanh():
    mean = RNG.uniform(-1, 1, size=200)
    std = RNG.uniform(0.05, 2.0, size=200)
    mean[:4], std[:4] = [0.0, 0.5, -0.9, 1.0], [0.3, 0.2, 0.1, 0.05]
    mu, log_std = losses.plan_to_presquash(jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32), -3.0, 1.0)
    want_mu, want_log_std = np_plan_to_presquash(mean, std, -3.0, 1.0)
    np.testing.assert_allclose(np.asarray(mu), want_mu, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.asarray(log_std), want_log_std, rtol=1e-4, atol=1e-4)
    # A narrow plan inside the box: the half-width is the linearized std / (1 - mean^2), and a
    # small planner Gaussian pushed through atanh has that std.
    _, narrow = losses.plan_to_presquash(jnp.array([0.5]), jnp.array([0.01]), -10.0, 2.0)
    assert float(jnp.exp(narrow[0])) == pytest.approx(0.01 / (1 - 0.25), rel=1e-3)
    x = np.random.default_rng(0).normal(0.5, 0.01, size=200_000)
    assert np.std(np.arctanh(x)) == pytest.approx(0.01 / (1 - 0.25), rel=0.02)


def test_kl_to_a_plan_at_the_action_bound_is_bounded_against_a_narrow_pi_reg():
    """h1hand-stand diverged when plans at an action bound met a narrow pi_reg: the old map sent
    mean 0.999 and std 0.05 to N(3.8, e^2) in pre-squash space (the linearized std 25, clipped),
    and the forward KL from it to pi_reg at its initial std e^-4 was 8e4 per dimension. Now
    the plan's pre-squash std stays bounded, the KL is a mean over dimensions, and pi_reg's log
    std cannot fall below -3: for every plan, saturated or not, and a pi_reg anywhere in
    [-4, 4] at its narrowest, the KL and its gradient stay below the closed-form worst case."""
    a = 61
    plan_mean = jnp.asarray(RNG.choice([-1.0, -0.9999, 0.999, 1.0, 0.0], size=(64, a)), jnp.float32)
    plan_std = jnp.asarray(RNG.choice([0.05, 0.3, 2.0], size=(64, a)), jnp.float32)
    mean = jnp.asarray(RNG.uniform(-4, 4, size=(64, a)), jnp.float32)
    low, high = -3.0, 1.0
    raw = jnp.full((64, a), -20.0)  # the network's log-std output far below the floor: std e^-3
    mu, log_std = losses.plan_to_presquash(plan_mean, plan_std, low, high)
    assert float(jnp.max(jnp.exp(log_std))) <= np.arctanh(0.999) + 1e-4

    def kl(mean, raw):
        return losses.forward_kl_to_plan(mu, jnp.exp(log_std), mean, gm.log_std_bounded(raw, low, high))

    values = np.asarray(kl(mean, raw))
    sigma_p, gap, sigma_r = np.exp(high), np.arctanh(0.999) + 4.0, np.exp(low)
    worst = high - low + (sigma_p**2 + gap**2) / (2 * sigma_r**2)  # per dimension, hence for the mean
    assert np.isfinite(values).all() and values.max() <= worst
    grad_mean, grad_raw = jax.grad(lambda m, r: jnp.sum(kl(m, r)), argnums=(0, 1))(mean, raw)
    assert np.isfinite(np.asarray(grad_mean)).all() and np.isfinite(np.asarray(grad_raw)).all()
    assert float(jnp.max(jnp.abs(grad_mean))) <= gap / sigma_r**2 / a
    # The old map at the bound against pi_reg at its old initial std: far beyond that worst case.
    old_log_std = np.clip(np.log(0.05 / (1 - 0.999**2)), -10.0, 2.0)
    old = old_log_std - (-4.0) + np.exp(2 * old_log_std) / (2 * np.exp(-8.0)) - 0.5
    assert old > 10 * worst / a and old > 8e4


def test_ungated_distillation_losses_match_the_closed_form_kls(gem):
    cfg, model, state = gem
    cfg_no_gate = load(["algo=gem_no_gpd", "preset=tiny"])
    params = state.params
    H, B = cfg.planner.horizon, 8
    zs = model.encode(params, jnp.asarray(RNG.normal(size=(H + 1, B, OBS)), jnp.float32))
    mask = jnp.asarray(np.concatenate([np.ones((1, B)), RNG.uniform(size=(H - 1, B)) < 0.7]), jnp.float32)
    batch = replay.Batch(
        obs=jnp.zeros((H + 1, B, OBS)), action=jnp.zeros((H, B, A)), reward=jnp.zeros((H, B)),
        terminated=jnp.zeros((H, B), bool), plan_mean=jnp.asarray(RNG.uniform(-0.9, 0.9, size=(H, B, A)), jnp.float32),
        plan_std=jnp.asarray(RNG.uniform(0.05, 1.0, size=(H, B, A)), jnp.float32), mask=mask,
        planned=jnp.asarray(RNG.uniform(size=(H, B)) < 0.8).at[:, 0].set(True),  # seed-phase rows: not plans
        env=jnp.zeros(B, jnp.int32), start=jnp.zeros(B, jnp.int32))
    scales = {"scale": jnp.float32(1.0), "kl_scale": jnp.float32(1.0)}
    _, (_, metrics) = agent.policy_losses(model, params, zs, batch, scales, jax.random.PRNGKey(0), cfg_no_gate)

    def kl(mp, lsp, mq, lsq):  # KL(N_p || N_q), float64, mean over the action
        return (lsq - lsp + (np.exp(2 * lsp) + (mp - mq) ** 2) / (2 * np.exp(2 * lsq)) - 0.5).mean(-1)

    p_mu, p_ls = np_plan_to_presquash(np.asarray(batch.plan_mean, np.float64), np.asarray(batch.plan_std, np.float64),
                                      model.cfg.log_std_min, model.cfg.log_std_max)
    w = np.asarray(mask, np.float64) * np.asarray(batch.planned, np.float64)
    rho = cfg.optim.rho ** np.arange(H)
    for role, key, forward in (("reg", "loss/pi_reg", True), ("bc", "loss/pi_bc", False)):
        mean, log_std = (np.asarray(x, np.float64)[:H] for x in dist(model, params, zs, role))
        d = kl(p_mu, p_ls, mean, log_std) if forward else kl(mean, log_std, p_mu, p_ls)
        want = np.mean(rho * (d * w).sum(1) / w.sum(1))
        assert float(metrics[key]) == pytest.approx(want, rel=1e-4), role
    for role in ("bc", "reg"):  # ungated: every real plan inside its episode is distilled
        assert float(metrics[f"gate_count/{role}_passed"]) == float(metrics[f"gate_count/{role}_targets"]) == w.sum()


# ----------------------------------------------------------------------------- lazy reanalyze


def test_reanalyze_replans_the_slice_and_writes_it_back_where_the_episode_continues():
    cfg = load(["algo=pompc_lr", "preset=tiny", "reanalyze_batch=3"])
    model = agent.model_for(cfg, OBS, A)
    state = agent.init_agent(jax.random.PRNGKey(0), model, cfg)
    H, rows, n = cfg.planner.horizon, 40, 2
    buf = replay.init_replay(n, rows, OBS, A)
    buf = buf.replace(obs=jnp.asarray(RNG.normal(size=(n, rows, OBS)), jnp.float32),
                      plan_mean=jnp.full((n, rows, A), 0.25), plan_std=jnp.full((n, rows, A), 0.5),
                      written=jnp.full(n, rows, jnp.int32))
    batch = replay.sample(buf, jax.random.PRNGKey(1), 5, H)
    batch = batch.replace(mask=batch.mask.at[1, 0].set(0.0))  # sub-trajectory 0 leaves its episode after t=0
    new_buf, new_batch = jax.jit(lambda b, bt, k: reanalyze.reanalyze(state, b, bt, k, model, cfg, 0.9))(
        buf, batch, jax.random.PRNGKey(2))

    z = model.encode(state.params, batch.obs[:H, :3].reshape(H * 3, OBS))
    cold = jnp.zeros((H * 3, 1, H, A))
    direct = acting.plan_latents(state, z, cold, jax.random.PRNGKey(2), model, cfg, 0.9)
    want_mean = np.asarray(direct.mean[:, 0]).reshape(H, 3, A)
    written = np.zeros((n, rows), int)
    targets = [(t, b, int(batch.env[b]), (int(batch.start[b]) + t + 1) % rows) for t in range(H) for b in range(3)]
    for t, b, env, row in targets:
        if float(batch.mask[t, b]) > 0:
            written[env, row] += 1
            np.testing.assert_allclose(np.asarray(new_batch.plan_mean[t, b]), want_mean[t, b], atol=1e-5)
        else:
            np.testing.assert_allclose(np.asarray(new_batch.plan_mean[t, b]), 0.25)
    for t, b, env, row in targets:
        if float(batch.mask[t, b]) > 0 and written[env, row] == 1:  # rows two valid samples share: either wins
            np.testing.assert_allclose(np.asarray(new_buf.plan_mean[env, row]), want_mean[t, b], atol=1e-5)
    written = written > 0
    # Nothing else in the buffer changed, and the batch's other sub-trajectories kept their targets.
    untouched = ~written
    np.testing.assert_array_equal(np.asarray(new_buf.plan_mean)[untouched], np.asarray(buf.plan_mean)[untouched])
    np.testing.assert_array_equal(np.asarray(new_batch.plan_mean[:, 3:]), np.asarray(batch.plan_mean[:, 3:]))
    assert written.sum() > 0 and not np.allclose(want_mean, 0.25)
    # Re-planned rows are real plans from now on (the buffer's rows were seed-phase rows).
    np.testing.assert_array_equal(np.asarray(new_buf.planned), written)
    np.testing.assert_array_equal(np.asarray(new_batch.planned[:, :3]), np.asarray(batch.mask[:, :3]) > 0)
    assert not np.asarray(new_batch.planned[:, 3:]).any()
