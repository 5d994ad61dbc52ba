"""The training phases and the stability fixes of the h1hand-stand divergence, each against a
direct reference: the termination model (its loss, planning stops after a predicted
termination), per-policy gradient clipping, pretraining updates that leave the policies
alone, target Qs without dropout, no running scale in the Q target, the value weight of two
Q ensembles, and the suites' seed phases. The train loop's pretraining phase (policies
untouched, no reanalyze) is checked on every variant in tests/test_variants.py.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from gem_mjx import acting, agent, losses, planner, replay, schedule
from gem_mjx.config import load
from gem_mjx.planner import LatentModel

OBS, A = 5, 3
RNG = np.random.default_rng(7)


def tiny(*args):
    return load(["preset=tiny", *args])


@pytest.fixture(scope="module")
def gem_term():
    """A tiny GEM-MPC agent with a termination head and random non-zero heads."""
    cfg = tiny("algo=gem", "model.termination=true")
    model = agent.model_for(cfg, OBS, A)
    state = agent.init_agent(jax.random.PRNGKey(0), model, cfg)
    params = jax.tree.map(lambda x: x + 0.3 * jax.random.normal(jax.random.PRNGKey(x.size), x.shape), state.params)
    return cfg, model, state.replace(params=params, target_qs=params["qs"])


def random_batch(cfg, b=8, terminated_frac=0.3):
    h = cfg.planner.horizon
    mask = np.concatenate([np.ones((1, b)), RNG.uniform(size=(h - 1, b)) < 0.8])
    return replay.Batch(
        obs=jnp.asarray(RNG.normal(size=(h + 1, b, OBS)), jnp.float32),
        action=jnp.asarray(RNG.uniform(-1, 1, size=(h, b, A)), jnp.float32),
        reward=jnp.asarray(RNG.uniform(size=(h, b)), jnp.float32),
        terminated=jnp.asarray(RNG.uniform(size=(h, b)) < terminated_frac),
        plan_mean=jnp.asarray(RNG.uniform(-0.9, 0.9, size=(h, b, A)), jnp.float32),
        plan_std=jnp.asarray(RNG.uniform(0.05, 1.0, size=(h, b, A)), jnp.float32),
        planned=jnp.ones((h, b), bool), mask=jnp.asarray(mask, jnp.float32),
        env=jnp.zeros(b, jnp.int32), start=jnp.zeros(b, jnp.int32))


# ----------------------------------------------------------------------------- termination


def test_planning_stops_rewards_and_bootstrap_after_the_first_predicted_termination():
    # A toy latent model: z is a scalar that adds the action; reaching z > 1 terminates.
    gamma, h, b = 0.9, 4, 64
    z0 = RNG.uniform(-1, 1, size=(b, 1))
    actions = RNG.uniform(-0.8, 0.8, size=(h, b, 1))
    model = LatentModel(
        next=lambda z, a: z + a,
        reward=lambda z, a: 1.0 + z[:, 0] - a[:, 0] ** 2,
        policy=None,
        terminal_value=lambda z, key: 10.0 + 3.0 * z[:, 0],
        terminated=lambda z: (z[:, 0] > 1.0).astype(jnp.float32),
    )
    got = planner.estimate_value(model, jnp.asarray(z0, jnp.float32), jnp.asarray(actions, jnp.float32), gamma,
                                 jax.random.PRNGKey(0))
    want = np.zeros(b)
    for i in range(b):  # float64, one trajectory at a time
        z, alive = z0[i, 0], True
        for t in range(h):
            if alive:
                want[i] += gamma**t * (1.0 + z - actions[t, i, 0] ** 2)
            z = z + actions[t, i, 0]
            alive = alive and not z > 1.0
        if alive:
            want[i] += gamma**h * (10.0 + 3.0 * z)
    ended = want < 5.0  # some trajectories terminate, some do not
    assert 0 < ended.sum() < b
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)


def test_gem_trajectory_value_masks_with_the_termination_head(gem_term):
    """eq:alg_evaluation with the termination model, on the real network (branch scoring uses the
    same estimate): the head's > 0.5 decisions gate rewards and the two-Q bootstrap."""
    cfg, model, state = gem_term
    params = state.params
    z0 = model.encode(params, jnp.asarray(RNG.normal(size=(32, OBS)), jnp.float32))
    actions = jnp.asarray(RNG.uniform(-1, 1, size=(cfg.planner.horizon, 32, A)), jnp.float32)
    # Centre the head's logits at the second latent so that some rollouts terminate and some do not.
    head = params["termination_head"]
    logit = model.termination_logit(params, model.next(params, model.next(params, z0, actions[0]), actions[1]))
    head = {**head, "out": {**head["out"], "bias": head["out"]["bias"] - jnp.median(logit)}}
    params = {**params, "termination_head": head}
    key = jax.random.PRNGKey(5)
    blm = acting.branched_latent_model(model, params)
    got = np.asarray(planner.estimate_value(blm, z0, actions, 0.9, key))
    untouched = dataclasses.replace(blm, terminated=None)
    z, ret, alive = z0, np.zeros(32), np.ones(32)
    for t in range(cfg.planner.horizon):
        ret += 0.9**t * alive * np.asarray(model.reward(params, z, actions[t]), np.float64)
        z = model.next(params, z, actions[t])
        alive *= 1.0 - (1.0 / (1.0 + np.exp(-np.asarray(model.termination_logit(params, z), np.float64))) > 0.5)
    bootstrap = np.asarray(untouched.terminal_value(z, key), np.float64)
    want = ret + 0.9 ** cfg.planner.horizon * alive * bootstrap
    assert 0 < alive.sum() < 32
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def test_termination_loss_is_the_masked_binary_cross_entropy():
    logits = RNG.normal(scale=3, size=(3, 10))
    terminated = RNG.uniform(size=(3, 10)) < 0.4
    mask = (RNG.uniform(size=(3, 10)) < 0.7).astype(np.float64)
    got = float(losses.termination_loss(jnp.asarray(logits, jnp.float32), jnp.asarray(terminated),
                                        jnp.asarray(mask, jnp.float32)))
    p = 1.0 / (1.0 + np.exp(-logits))
    bce = -(terminated * np.log(p) + (1 - terminated) * np.log(1 - p))
    want = np.mean([(bce[t] * mask[t]).sum() / mask[t].sum() for t in range(3)])
    assert got == pytest.approx(want, rel=1e-5)


def test_termination_head_is_on_for_tasks_that_can_end_early():
    h1 = envs.make("h1hand-stand")
    cartpole = envs.make("cartpole-swingup")
    assert h1.can_terminate and envs.wrap_for_training(h1, 2).can_terminate
    assert not cartpole.can_terminate and not envs.make("humanoid-walk").can_terminate
    cfg = load(["algo=gem"])
    assert agent.model_for(cfg, OBS, A, can_terminate=True).termination
    assert not agent.model_for(cfg, OBS, A, can_terminate=False).termination
    assert not agent.model_for(load(["model.termination=false"]), OBS, A, can_terminate=True).termination
    assert "termination_head" in agent.model_for(cfg, OBS, A, can_terminate=True).init(jax.random.PRNGKey(0))


def test_seed_phase_is_ten_thousand_steps_on_humanoidbench():
    assert schedule.default_seed_steps(envs.make("h1hand-stand")) == 10_000
    assert schedule.default_seed_steps(envs.make("h1-walk")) == 10_000
    assert schedule.default_seed_steps(envs.make("cartpole-swingup")) == 2500  # max(1000, 5 * 500)


# ----------------------------------------------------------------------------- the update


def test_each_policy_is_clipped_on_its_own():
    grads = {
        "encoder": {"w": jnp.full((4,), 3.0)},
        "policies": {"a": jnp.asarray(RNG.normal(size=(3, 5, 2)), jnp.float32),
                     "b": jnp.asarray(RNG.normal(size=(3, 7)), jnp.float32)},
    }
    grads["policies"] = jax.tree.map(lambda g: g * jnp.array([0.5, 100.0, 1e6]).reshape((3,) + (1,) * (g.ndim - 1)),
                                     grads["policies"])
    clipped, wm_norm, norms = agent.clip_by_part(grads, 20.0)
    rows = [np.sqrt(sum(np.sum(np.asarray(g[p], np.float64) ** 2) for g in grads["policies"].values()))
            for p in range(3)]
    np.testing.assert_allclose(np.asarray(norms), rows, rtol=1e-5)
    assert rows[0] < 20 < rows[1] < rows[2]
    for name, g in grads["policies"].items():
        np.testing.assert_allclose(np.asarray(clipped["policies"][name][0]), np.asarray(g[0]), rtol=1e-6)  # untouched
        for p in (1, 2):
            np.testing.assert_allclose(np.asarray(clipped["policies"][name][p]), np.asarray(g[p]) * 20.0 / rows[p],
                                       rtol=1e-4)
    assert float(wm_norm) == pytest.approx(6.0)
    np.testing.assert_allclose(np.asarray(clipped["encoder"]["w"]), 3.0)


def _update(state, batch, model, cfg, train_policies=True):
    return jax.jit(lambda s, b, k, p: agent.update(s, b, k, model, cfg, 0.95, p))(
        state, batch, jax.random.PRNGKey(3), jnp.bool_(train_policies))


def test_pretraining_updates_leave_the_policies_and_their_optimizer_alone(gem_term):
    cfg, model, state = gem_term
    state = state.replace(scale=jnp.float32(4.0))
    batch = random_batch(cfg)
    pre, metrics = _update(state, batch, model, cfg, train_policies=False)
    post, _ = _update(state, batch, model, cfg, train_policies=True)
    same = lambda a, b: all(np.array_equal(np.asarray(x), np.asarray(y))  # noqa: E731
                            for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    assert same(pre.params["policies"], state.params["policies"])
    assert same(pre.opt_state.inner_states["pi"], state.opt_state.inner_states["pi"])
    assert float(pre.scale) == 4.0 and float(pre.kl_scale) == 1.0
    for part in ("encoder", "dynamics", "reward_head", "qs", "termination_head"):
        assert not same(pre.params[part], state.params[part]), part
    assert not same(post.params["policies"], state.params["policies"])  # a real update moves them
    assert float(post.scale) != 4.0
    assert all(np.isfinite(float(v)) for v in jax.tree.leaves(metrics))


def test_q_target_does_not_depend_on_the_running_scale(gem_term):
    cfg, model, state = gem_term
    batch = random_batch(cfg)
    _, small = _update(state.replace(scale=jnp.float32(1.0)), batch, model, cfg)
    _, large = _update(state.replace(scale=jnp.float32(1e4)), batch, model, cfg)
    for key in ("value/td_target", "value/td_target_bc", "loss/value", "loss/value_bc", "loss/world_model"):
        assert float(small[key]) == float(large[key]), key
    assert float(small["pi/scale"]) != float(large["pi/scale"])


def test_target_qs_run_without_dropout(gem_term):
    cfg, model, state = gem_term
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, dropout=0.5))
    model = dataclasses.replace(model, cfg=cfg.model)
    batch = random_batch(cfg)
    key = jax.random.PRNGKey(8)
    _, (_, metrics) = agent.world_model_loss(model, state.params, state, batch, key, cfg, 0.95)
    key_td, _ = jax.random.split(key)
    next_z = model.encode(state.params, batch.obs[1:])
    weight = agent.kl_weight(cfg, A)
    want = losses.td_targets(model, state.params, state.target_qs, next_z, batch.reward, batch.terminated, key_td,
                             0.95, weight)
    for g, name in enumerate(("value/td_target", "value/td_target_bc")):
        assert float(metrics[name]) == pytest.approx(float(losses.masked_mean(want[g], batch.mask)), rel=1e-6)
    # and the reference is deterministic: the same heads at the same actions, no dropout noise
    again = losses.td_targets(model, state.params, state.target_qs, next_z, batch.reward, batch.terminated,
                              key_td, 0.95, weight)
    np.testing.assert_array_equal(np.asarray(want), np.asarray(again))


def test_two_q_ensembles_share_tdmpc2s_value_weight(gem_term):
    cfg, model, state = gem_term
    batch = random_batch(cfg)
    total, (_, m) = agent.world_model_loss(model, state.params, state, batch, jax.random.PRNGKey(1), cfg, 0.95)
    o = cfg.optim
    want = (o.consistency_coef * m["loss/consistency"] + o.reward_coef * m["loss/reward"]
            + o.value_coef * 0.5 * (m["loss/value"] + m["loss/value_bc"]) + o.termination_coef * m["loss/termination"])
    assert float(total) == pytest.approx(float(want), rel=1e-6)
    assert float(m["loss/termination"]) > 0
