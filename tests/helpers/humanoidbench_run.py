"""Compile and run HumanoidBench tasks on CPU; print one JSON line per task (for tests).

Run as a subprocess by tests/test_humanoidbench_physics.py, so that two processes compile
at once at XLA's lowest CPU optimization level:

    python tests/helpers/humanoidbench_run.py smoke h1hand-walk h1-pole ...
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


def smoke(name: str) -> dict:
    """Reset and a few random steps of NUM_ENVS copies, in one jitted function."""
    env = envs.make(name)
    batched = VmapWrapper(env, NUM_ENVS)

    @jax.jit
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

    first, obs, reward, metrics, qpos, qvel = jax.device_get(run(jax.random.PRNGKey(0)))
    finite = all(np.isfinite(x).all() for x in (first, obs, reward, qpos, qvel, *metrics.values()))
    return {"task": name, "action_size": env.action_size, "reset_obs_shape": list(first.shape),
            "obs_shape": list(obs.shape), "reward_shape": list(reward.shape), "finite": bool(finite),
            "metrics": sorted(metrics), "rewards": np.asarray(reward).tolist()}


def rollout(name: str, steps: int = 1000) -> dict:
    """One env for ``steps`` agent steps under random actions, and holding the keyframe's joint
    positions as targets; per step head height, pelvis height, upright, and whether it ended."""
    env = envs.make(name)
    m = env.mj_model
    lo, hi = m.actuator_ctrlrange.T
    # The position targets that equal the keyframe's joint positions (tendon actuators: their
    # joints' sum, as each drives a coupled pair), mapped back into [-1, 1].
    keyframe = np.asarray(env._keyframe, np.float64)
    target = np.zeros(m.nu)
    for a in range(m.nu):
        if m.actuator_trntype[a] == 0:  # joint transmission
            target[a] = keyframe[m.jnt_qposadr[m.actuator_trnid[a, 0]]]
        else:  # tendon: sum of its joints' coefficient * angle
            tendon = m.actuator_trnid[a, 0]
            for w in range(m.tendon_adr[tendon], m.tendon_adr[tendon] + m.tendon_num[tendon]):
                target[a] += m.wrap_prm[w] * keyframe[m.jnt_qposadr[m.wrap_objid[w]]]
    hold = np.clip(2 * (target - lo) / (hi - lo) - 1, -1, 1)

    @jax.jit
    def run(key, actions):
        state = env.reset(key)

        def body(state, action):
            state = env.step(state, action)
            d = state.data
            return state, (env.head_height(d), d.qpos[2], env.torso_upright(d), state.done,
                           jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)))

        return jax.lax.scan(body, state, actions)[1]

    random = np.asarray(jax.random.uniform(jax.random.PRNGKey(1), (steps, m.nu), minval=-1, maxval=1))
    out = {"task": name}
    for label, actions in (("random", random), ("hold", np.broadcast_to(hold, (steps, m.nu)))):
        head, pelvis, upright, done, finite = (np.asarray(x).tolist() for x in run(jax.random.PRNGKey(0),
                                                                                      jnp.asarray(actions)))
        out[label] = {"head": head, "pelvis_z": pelvis, "upright": upright, "done": done, "finite": finite}
    return out


if __name__ == "__main__":
    mode, names = sys.argv[1], sys.argv[2:]
    for name in names:
        start = time.perf_counter()
        result = smoke(name) if mode == "smoke" else rollout(name)
        print(json.dumps({**result, "seconds": round(time.perf_counter() - start, 1)}), flush=True)
