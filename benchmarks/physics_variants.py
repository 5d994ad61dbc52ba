"""Time raw ``mjx.step`` for solver / integrator variants of a task's model.

    PYTHONPATH=$PWD python benchmarks/physics_variants.py [num_envs] [steps]

Used to choose MJX-friendly settings: on a GPU each iteration of MJX's solver and
line-search while-loops costs a kernel round, so loop counts matter more than FLOPs.
"""

import sys
import time

import jax
import jax.numpy as jnp
import mujoco

from envs._mjx import mjx
from envs.tasks import cartpole, pendulum


def variants():
    cp = cartpole.CARTPOLE_XML
    pd = pendulum.PENDULUM_XML
    ours = 'integrator="RK4" iterations="1" ls_iterations="4"'
    assert ours in cp
    yield "cartpole rk4 (DMC)", cp.replace(ours, 'integrator="RK4"')
    yield "cartpole rk4 it1 ls4 (ours)", cp
    yield "cartpole euler", cp.replace(ours, "")
    yield "cartpole euler it1 ls4", cp.replace(ours, 'iterations="1" ls_iterations="4"')
    yield "pendulum euler (DMC)", pd
    yield "pendulum euler it1 ls4", pd.replace('timestep="0.02"', 'timestep="0.02" iterations="1" ls_iterations="4"')


def time_variant(xml, num_envs, steps):
    m = mujoco.MjModel.from_xml_string(xml)
    mx = mjx.put_model(m, impl="jax")
    qpos = jnp.tile(jnp.asarray(m.qpos0, jnp.float32), (num_envs, 1))
    qpos = qpos + 0.1 * jax.random.normal(jax.random.PRNGKey(0), qpos.shape)
    data = jax.jit(jax.vmap(lambda q: mjx.forward(mx, mjx.make_data(mx).replace(qpos=q))))(qpos)
    data = jax.device_put(data)

    def roll(d):
        return jax.lax.scan(lambda d, _: (jax.vmap(lambda x: mjx.step(mx, x))(d), None), d, None, length=steps)[0]

    start = time.perf_counter()
    f = jax.jit(roll).lower(data).compile()
    compile_s = time.perf_counter() - start
    data = f(data)
    jax.block_until_ready(data)
    times = []
    for _ in range(3):
        start = time.perf_counter()
        data = f(data)
        jax.block_until_ready(data)
        times.append(time.perf_counter() - start)
    return compile_s, 1000 * min(times) / steps


def main():
    num_envs = int(sys.argv[1]) if len(sys.argv) > 1 else 256
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 100
    print(f"device {jax.devices()[0].device_kind}, {num_envs} envs, {steps} physics steps per call")
    print(f"{'variant':28s} {'compile s':>9s} {'ms/physics step':>16s}")
    for name, xml in variants():
        compile_s, ms = time_variant(xml, num_envs, steps)
        print(f"{name:28s} {compile_s:9.1f} {ms:16.3f}", flush=True)


if __name__ == "__main__":
    main()
