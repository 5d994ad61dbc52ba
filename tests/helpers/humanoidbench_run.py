"""Compile and run HumanoidBench tasks on CPU; print one JSON line per task (for tests).

Run as a subprocess by tests/test_humanoidbench_physics.py, so that two processes compile
at once (the XLA flags are that test's choice):

    python tests/helpers/humanoidbench_run.py smoke h1hand-walk h1-pole ...   (compiled and run)
    python tests/helpers/humanoidbench_run.py trace h1hand-run ...            (traced only)
    python tests/helpers/humanoidbench_run.py rollout h1hand-walk
"""

import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

_CACHE = Path(os.environ.get("GEM_MJX_JAX_CACHE", Path.home() / ".cache" / "gem-mjx" / "jax"))
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)

import envs  # noqa: E402
from envs.wrappers import VmapWrapper  # noqa: E402

NUM_ENVS, STEPS = 2, 2


def smoke(name: str, compile: bool = True) -> dict:
    """Reset and a few random steps of NUM_ENVS copies, in one jitted function; with
    ``compile=False`` one reset and one step of a single env are only traced
    (``jax.eval_shape``): shapes and metric names without XLA's compile, which costs 20-50 s
    per task on a 2-core CPU, and without vmap and scan, which made the trace of an h1hand
    task about twice as long (the compiled tasks run under both)."""
    env = envs.make(name)
    if not compile:
        state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
        after = jax.eval_shape(env.step, state, jax.ShapeDtypeStruct((env.action_size,), jnp.float32))
        return {"task": name, "compiled": False, "action_size": env.action_size,
                "reset_obs_shape": list(state.obs.shape), "obs_shape": list(after.obs.shape),
                "reward_shape": list(after.reward.shape), "metrics": sorted(after.metrics)}
    batched = VmapWrapper(env, NUM_ENVS)

    def run(key):
        key_reset, key_act = jax.random.split(key)
        state = batched.reset(key_reset)

        def body(state, key):
            action = jax.random.uniform(key, (NUM_ENVS, env.action_size), minval=-1, maxval=1)
            state = batched.step(state, action)
            return state, (state.obs, state.reward, state.metrics)

        first = state.obs
        state, (obs, reward, metrics) = jax.lax.scan(body, state, jax.random.split(key_act, STEPS))
        return first, obs, reward, metrics, state.data.qpos, state.data.qvel

    first, obs, reward, metrics, qpos, qvel = jax.device_get(jax.jit(run)(jax.random.PRNGKey(0)))
    finite = all(np.isfinite(x).all() for x in (first, obs, reward, qpos, qvel, *metrics.values()))
    return {"task": name, "compiled": True, "action_size": env.action_size, "reset_obs_shape": list(first.shape),
            "obs_shape": list(obs.shape), "reward_shape": list(reward.shape), "finite": bool(finite),
            "metrics": sorted(metrics), "rewards": np.asarray(reward).tolist()}


# Ankle balance feedback for the "balance" rollout: push the centre of mass towards a point
# 4 cm ahead of the foot sites (the middle of the sole; the keyframe stands with it above the
# ankles, 5 cm from the heel edge), in rad of ankle target per m and per m/s.
BALANCE_SETPOINT, BALANCE_KP, BALANCE_KD = 0.04, 20.0, 2.0


def keyframe_action(env) -> np.ndarray:
    """The action in [-1, 1] whose position targets equal the keyframe's joint positions
    (tendon actuators: their joints' weighted sum, as each drives a coupled pair)."""
    m = env.mj_model
    lo, hi = m.actuator_ctrlrange.T
    keyframe = np.asarray(env._keyframe, np.float64)
    target = np.zeros(m.nu)
    for a in range(m.nu):
        if m.actuator_trntype[a] == 0:  # joint transmission
            target[a] = keyframe[m.jnt_qposadr[m.actuator_trnid[a, 0]]]
        else:
            tendon = m.actuator_trnid[a, 0]
            for w in range(m.tendon_adr[tendon], m.tendon_adr[tendon] + m.tendon_num[tendon]):
                target[a] += m.wrap_prm[w] * keyframe[m.jnt_qposadr[m.wrap_objid[w]]]
    return np.clip(2 * (target - lo) / (hi - lo) - 1, -1, 1)


def rollout(name: str, steps: int = 1000) -> dict:
    """One env for ``steps`` agent steps under three action streams: random actions; holding
    the keyframe's joint positions as targets ("hold"); and the same targets with the ankle
    balance feedback above ("balance"). Per step: head height, pelvis height, upright, done,
    finite. One compiled function serves all three (feedback gain 0 for the first two)."""
    env = envs.make(name)
    m = env.mj_model
    lo, hi = m.actuator_ctrlrange.T
    ankles = np.array([m.actuator(f"{side}_ankle").id for side in ("left", "right")])
    # ctrl change of 1 rad -> action change 2 / (hi - lo) on the ankle actuators only
    ankle_scale = np.zeros(m.nu, np.float32)
    ankle_scale[ankles] = 2.0 / (hi - lo)[ankles]
    root, feet = m.body("pelvis").id, [m.site(f"{side}_foot").id for side in ("left", "right")]

    def com_ahead_of_feet(d):
        return d.subtree_com[root, 0] - 0.5 * (d.site_xpos[feet[0], 0] + d.site_xpos[feet[1], 0]) - BALANCE_SETPOINT

    @jax.jit
    def run(key, actions, gains):
        state = env.reset(key)

        def body(carry, action):
            state, previous, t = carry
            # The reset computes kinematics only (no subtree_com): no feedback on the first step.
            error = jnp.where(t > 0, com_ahead_of_feet(state.data), 0.0)
            rate = jnp.where(t > 1, (error - previous) / env.dt, 0.0)
            feedback = gains[0] * error + gains[1] * rate
            state = env.step(state, jnp.clip(action + feedback * ankle_scale, -1, 1))
            d = state.data
            return (state, error, t + 1), (env.head_height(d), d.qpos[2], env.torso_upright(d), state.done,
                                    jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)))

        return jax.lax.scan(body, (state, jnp.float32(0), jnp.int32(0)), actions)[1]

    random = np.asarray(jax.random.uniform(jax.random.PRNGKey(1), (steps, m.nu), minval=-1, maxval=1))
    hold = np.broadcast_to(keyframe_action(env), (steps, m.nu))
    out = {"task": name}
    for label, actions, gains in (("random", random, (0.0, 0.0)), ("hold", hold, (0.0, 0.0)),
                                  ("balance", hold, (BALANCE_KP, BALANCE_KD))):
        series = run(jax.random.PRNGKey(0), jnp.asarray(actions, jnp.float32), jnp.asarray(gains, jnp.float32))
        head, pelvis, upright, done, finite = (np.asarray(x).tolist() for x in series)
        out[label] = {"head": head, "pelvis_z": pelvis, "upright": upright, "done": done, "finite": finite}
    return out


if __name__ == "__main__":
    mode, names = sys.argv[1], sys.argv[2:]
    for name in names:
        start = time.perf_counter()
        result = rollout(name) if mode == "rollout" else smoke(name, compile=mode == "smoke")
        print(json.dumps({**result, "seconds": round(time.perf_counter() - start, 1)}), flush=True)
