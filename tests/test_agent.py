"""The agent (agent.py, reanalyze.py): TD-MPC2's optimization defaults, the optimizer's
per-part learning rates and Adam epsilons, gradient clipping per part and per policy, one
update (Polyak targets, pretraining that leaves the policies alone, a Q target that does not
see the running scale), and lazy reanalyze's write-back into the replay buffer."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from gem_mjx import acting, agent, planner, reanalyze, replay
from gem_mjx.config import Config, load
from gem_mjx.world_model import WorldModel
from helpers.references import A, OBS, random_batch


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
    params = jax.eval_shape(model.init, jax.random.PRNGKey(0))
    opt = agent.make_optimizer(cfg)

    @jax.jit
    def first_updates(scale):
        grads = jax.tree.map(lambda x: jnp.full(x.shape, scale, x.dtype), params)
        zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), params)
        return opt.update(grads, opt.init(zeros), zeros)[0]

    # Adam's first step moves every weight by lr * g / (|g| + eps).
    updates = first_updates(1.0)
    enc = np.abs(np.asarray(jax.tree.leaves(updates["encoder"])[0])).max()
    dyn = np.abs(np.asarray(jax.tree.leaves(updates["dynamics"])[0])).max()
    np.testing.assert_allclose(enc / dyn, 0.3, rtol=1e-4)
    updates = first_updates(1e-5)
    pi = np.abs(np.asarray(jax.tree.leaves(updates["policies"])[0])).max()
    dyn = np.abs(np.asarray(jax.tree.leaves(updates["dynamics"])[0])).max()
    np.testing.assert_allclose(pi, cfg.optim.lr * 1e-5 / (1e-5 + 1e-5), rtol=1e-3)  # eps 1e-5
    np.testing.assert_allclose(dyn, cfg.optim.lr * 1e-5 / (1e-5 + 1e-8), rtol=1e-3)  # eps 1e-8


def test_gradients_are_clipped_per_part_at_20():
    grads = {"encoder": {"w": jnp.full(4, 30.0)}, "dynamics": {"w": jnp.zeros(4)}, "reward_head": {"w": jnp.zeros(1)},
             "qs": {"w": jnp.zeros(1)}, "policies": {"w": jnp.full((1, 4), 3.0)}}
    clipped, wm_norm, pi_norms = jax.jit(agent.clip_by_part, static_argnums=1)(grads, 20.0)
    assert float(wm_norm) == pytest.approx(60.0) and float(pi_norms[0]) == pytest.approx(6.0)
    assert float(optax.tree.norm({k: v for k, v in clipped.items() if k != "policies"})) == pytest.approx(20.0, rel=1e-5)
    np.testing.assert_allclose(np.asarray(clipped["policies"]["w"]), 3.0)


def test_each_policy_is_clipped_on_its_own():
    rng = np.random.default_rng(0)
    grads = {
        "encoder": {"w": jnp.full((4,), 3.0)},
        "policies": {"a": jnp.asarray(rng.normal(size=(3, 5, 2)), jnp.float32),
                     "b": jnp.asarray(rng.normal(size=(3, 7)), jnp.float32)},
    }
    grads["policies"] = jax.tree.map(lambda g: g * jnp.array([0.5, 100.0, 1e6]).reshape((3,) + (1,) * (g.ndim - 1)),
                                     grads["policies"])
    clipped, wm_norm, norms = jax.jit(agent.clip_by_part, static_argnums=1)(grads, 20.0)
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


# ----------------------------------------------------------------------------- one update


@functools.partial(jax.jit, static_argnums=(2, 3, 5))
def _jitted_update(state, batch, model, cfg, train_policies, discount):
    return agent.update(state, batch, jax.random.PRNGKey(3), model, cfg, discount, train_policies)


def _update(state, batch, model, cfg, train_policies=True, discount=0.95):
    return _jitted_update(state, batch, model, cfg, jnp.bool_(train_policies), discount)


def _same(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_polyak_target_update_with_tau():
    cfg = load(["algo=tdmpc2", "preset=tiny", "num_q=2", "horizon=3"])
    model = agent.model_for(cfg, OBS, A)
    state = jax.jit(lambda k: agent.init_agent(k, model, cfg))(jax.random.PRNGKey(0))
    new, metrics = _update(state, random_batch(cfg, np.random.default_rng(1)), model, cfg, discount=0.99)
    tau = cfg.optim.tau
    for t_old, t_new, p_new in zip(jax.tree.leaves(state.target_qs), jax.tree.leaves(new.target_qs),
                                   jax.tree.leaves(new.params["qs"])):
        np.testing.assert_allclose(np.asarray(t_new), (1 - tau) * np.asarray(t_old) + tau * np.asarray(p_new), rtol=1e-5, atol=1e-7)
    assert int(new.updates) == 1 and all(np.isfinite(float(v)) for v in metrics.values())


def test_pretraining_updates_leave_the_policies_and_their_optimizer_alone(gem_term):
    cfg, model, state = gem_term
    state = state.replace(scale=jnp.float32(4.0))
    batch = random_batch(cfg, np.random.default_rng(2))
    pre, metrics = _update(state, batch, model, cfg, train_policies=False)
    post, _ = _update(state, batch, model, cfg, train_policies=True)
    assert _same(pre.params["policies"], state.params["policies"])
    assert _same(pre.opt_state.inner_states["pi"], state.opt_state.inner_states["pi"])
    assert float(pre.scale) == 4.0 and float(pre.kl_scale) == 1.0
    for part in ("encoder", "dynamics", "reward_head", "qs", "termination_head"):
        assert not _same(pre.params[part], state.params[part]), part
    assert not _same(post.params["policies"], state.params["policies"])  # a real update moves them
    assert float(post.scale) != 4.0
    assert all(np.isfinite(float(v)) for v in jax.tree.leaves(metrics))


def test_q_target_does_not_depend_on_the_running_scale(gem_term):
    cfg, model, state = gem_term
    batch = random_batch(cfg, np.random.default_rng(3))
    _, small = _update(state.replace(scale=jnp.float32(1.0)), batch, model, cfg)
    _, large = _update(state.replace(scale=jnp.float32(1e4)), batch, model, cfg)
    for key in ("value/td_target", "value/td_target_bc", "loss/value", "loss/value_bc", "loss/world_model"):
        assert float(small[key]) == float(large[key]), key
    assert float(small["pi/scale"]) != float(large["pi/scale"])


# ----------------------------------------------------------------------------- lazy reanalyze


def test_reanalyze_replans_the_slice_and_writes_it_back_where_the_episode_continues():
    rng = np.random.default_rng(4)
    cfg = load(["algo=pompc_lr", "preset=tiny", "reanalyze_batch=3"])
    model = agent.model_for(cfg, OBS, A)
    state = jax.jit(lambda k: agent.init_agent(k, model, cfg))(jax.random.PRNGKey(0))
    H, rows, n = cfg.planner.horizon, 40, 2
    buf = replay.init_replay(n, rows, OBS, A)
    buf = buf.replace(obs=jnp.asarray(rng.normal(size=(n, rows, OBS)), jnp.float32),
                      plan_mean=jnp.full((n, rows, A), 0.25), plan_std=jnp.full((n, rows, A), 0.5),
                      written=jnp.full(n, rows, jnp.int32))
    batch = replay.sample(buf, jax.random.PRNGKey(1), 5, H)
    batch = batch.replace(mask=batch.mask.at[1, 0].set(0.0))  # sub-trajectory 0 leaves its episode after t=0
    new_buf, new_batch = jax.jit(lambda b, bt, k: reanalyze.reanalyze(state, b, bt, k, model, cfg, 0.9))(
        buf, batch, jax.random.PRNGKey(2))

    @jax.jit
    def direct_plan(state, obs):
        z = model.encode(state.params, obs.reshape(H * 3, OBS))
        cold = jnp.zeros((H * 3, 1, H, A))
        return acting.plan_latents(state, z, cold, jax.random.PRNGKey(2), model, cfg, 0.9).mean[:, 0]

    want_mean = np.asarray(direct_plan(state, batch.obs[:H, :3])).reshape(H, 3, A)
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
