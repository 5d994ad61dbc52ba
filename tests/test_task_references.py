"""Task rewards and observations against direct float64 references.

The humanoid reference uses MuJoCo's C library (``mj_forward`` + ``mj_subtreeVel``) on the
same qpos/qvel, and numpy formulas written from DM Control's definitions.
"""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.rewards import tolerance


def reference_tolerance(x, bounds, margin, sigmoid, value_at_margin):
    x = np.asarray(x, np.float64)
    lower, upper = bounds
    inside = (x >= lower) & (x <= upper)
    if margin == 0:
        return inside.astype(np.float64)
    d = np.where(x < lower, lower - x, x - upper) / margin
    if sigmoid == "gaussian":
        out = value_at_margin ** (d**2)
    elif sigmoid == "linear":
        out = np.clip(1 - d * (1 - value_at_margin), 0, None)
        out = np.where(d * (1 - value_at_margin) < 1, out, 0.0)
    else:
        s = d * math.sqrt(1 - value_at_margin)
        out = np.where(s < 1, 1 - s**2, 0.0)
    return np.where(inside, 1.0, out)


@pytest.mark.parametrize("sigmoid, value", [("gaussian", 0.1), ("gaussian", 0.5), ("linear", 0.0),
                                            ("linear", 0.3), ("quadratic", 0.0), ("quadratic", 0.2)])
@pytest.mark.parametrize("bounds, margin", [((0.0, 0.0), 1.0), ((1.4, math.inf), 0.35), ((-0.5, 0.25), 2.0),
                                            ((0.9, math.inf), 1.9), ((-1.0, 1.0), 0.0)])
def test_tolerance_matches_reference(sigmoid, value, bounds, margin):
    x = np.random.default_rng(0).uniform(-4, 4, size=500)
    got = np.asarray(tolerance(jnp.asarray(x, jnp.float32), bounds, margin, sigmoid, value))
    want = reference_tolerance(x.astype(np.float32), bounds, margin, sigmoid, value)
    np.testing.assert_allclose(got, want, atol=2e-6)
    assert ((got >= 0) & (got <= 1)).all()


def test_tolerance_rejects_bad_arguments():
    with pytest.raises(ValueError, match="unknown sigmoid 'cubic'; valid: gaussian, linear, quadratic"):
        tolerance(0.0, margin=1.0, sigmoid="cubic")
    with pytest.raises(ValueError, match="lower bound"):
        tolerance(0.0, bounds=(1.0, 0.0))
    with pytest.raises(ValueError, match="0 < value_at_margin < 1"):
        tolerance(0.0, margin=1.0, value_at_margin=0.0)


def _reference_humanoid(mj_model, qpos, qvel, ctrl, move_speed):
    data = mujoco.MjData(mj_model)
    data.qpos[:], data.qvel[:], data.ctrl[:] = qpos, qvel, ctrl
    mujoco.mj_forward(mj_model, data)
    mujoco.mj_subtreeVel(mj_model, data)
    torso = mj_model.body("torso").id
    frame = data.xmat[torso].reshape(3, 3)
    extremities = [
        (data.xpos[mj_model.body(f"{limb}_{side}").id] - data.xpos[torso]) @ frame
        for side in ("left", "right") for limb in ("hand", "foot")
    ]
    com_velocity = data.subtree_linvel[torso].copy()
    head_height = data.xpos[mj_model.body("head").id, 2]
    obs = np.concatenate([qpos[7:], [head_height], np.concatenate(extremities), frame[2], com_velocity, qvel])

    standing = reference_tolerance(head_height, (1.4, math.inf), 0.35, "gaussian", 0.1)
    upright = reference_tolerance(frame[2, 2], (0.9, math.inf), 1.9, "linear", 0.0)
    small_control = (4 + reference_tolerance(ctrl, (0, 0), 1.0, "quadratic", 0.0).mean()) / 5
    if move_speed == 0:
        move = reference_tolerance(com_velocity[:2], (0, 0), 2.0, "gaussian", 0.1).mean()
    else:
        speed = np.linalg.norm(com_velocity[:2])
        move = (5 * reference_tolerance(speed, (move_speed, math.inf), move_speed, "linear", 0.0) + 1) / 6
    return obs, small_control * standing * upright * move


@pytest.mark.slow  # compiles a full rollout or a train chunk
@pytest.mark.parametrize("task", ["humanoid-stand", "humanoid-walk"])
def test_humanoid_observation_and_reward_match_mujoco_c(task):
    env = envs.make(task)
    rng = np.random.default_rng(1)

    @jax.jit
    def observe_and_reward(qpos, qvel, ctrl):
        data = env.make_data(qpos, qvel).replace(ctrl=ctrl)
        reward, _, _, _ = env._reward(data, jnp.zeros(env.action_size), {})
        return env._observe(data, {}), reward

    for trial in range(3):
        reset = jax.jit(env.reset)(jax.random.PRNGKey(trial))
        qpos = np.asarray(reset.data.qpos, np.float64)
        qvel = rng.normal(scale=1.5, size=env.mj_model.nv)
        ctrl = rng.uniform(-1, 1, size=env.mj_model.nu)
        obs, reward = observe_and_reward(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32),
                                         jnp.asarray(ctrl, jnp.float32))
        ref_obs, ref_reward = _reference_humanoid(env.mj_model, qpos, qvel, ctrl, env._move_speed)
        np.testing.assert_allclose(np.asarray(obs), ref_obs, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(float(reward), ref_reward, rtol=1e-4, atol=1e-5)


@pytest.mark.slow  # compiles a full rollout or a train chunk
def test_humanoid_reset_is_random_in_range_and_off_the_floor():
    env = envs.make("humanoid-walk")
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 8))
    qpos = np.asarray(states.data.qpos)
    m = env.mj_model
    hinge = np.flatnonzero((m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE) & m.jnt_limited.astype(bool))
    adr = m.jnt_qposadr[hinge]
    lo, hi = m.jnt_range[hinge].T
    assert ((qpos[:, adr] >= lo - 1e-6) & (qpos[:, adr] <= hi + 1e-6)).all()
    np.testing.assert_allclose(np.linalg.norm(qpos[:, 3:7], axis=1), 1.0, atol=1e-5)
    assert np.unique(qpos[:, 3:7].round(4), axis=0).shape[0] == 8
    # Nothing penetrates the floor at the start (DMC redraws such states; we lift the body).
    for i in range(8):
        data = mujoco.MjData(m)
        data.qpos[:] = qpos[i]
        mujoco.mj_forward(m, data)
        assert all(data.contact[j].dist > -1e-4 for j in range(data.ncon))
