"""Pendulum swing-up with DM Control's model and sparse reward.

The MJCF is authored here after DM Control's ``pendulum.xml`` (1 kg point mass on a 0.5 m
massless pole, unit torque limit, 0.02 s timestep, contacts off). The reward is 1 while the
pole is within 8 degrees of upright, else 0; episodes start at a uniformly random angle.

TD-MPC2 convention: action repeat 2 (rewards summed), 500 agent steps per episode (1000
control steps), ``steps`` counts agent steps. Per agent step the reward lies in [0, 2].

Observation (3): the pole's vertical and horizontal orientation components, angular velocity.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco

from envs.base import MjxEnv
from envs.rewards import tolerance

PENDULUM_XML = """
<mujoco model="pendulum">
  <option timestep="0.02">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <light name="light" pos="0 0 2"/>
    <geom name="floor" size="2 2 0.2" type="plane" rgba="0.2 0.3 0.4 1"/>
    <body name="pole" pos="0 0 0.6">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.1"/>
      <geom name="base" type="cylinder" fromto="0 -0.03 0 0 0.03 0" size="0.021" mass="0" rgba="0.3 0.3 0.3 1"/>
      <geom name="pole" type="capsule" fromto="0 0 0 0 0 0.5" size="0.02" mass="0" rgba="0.7 0.5 0.3 1"/>
      <geom name="mass" type="sphere" pos="0 0 0.5" size="0.05" mass="1" rgba="0.8 0.2 0.2 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge" gear="1" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""

_COSINE_BOUND = math.cos(math.radians(8.0))


@dataclasses.dataclass(frozen=True)
class PendulumConfig:
    episode_length: int = 500
    action_repeat: int = 2


class PendulumSwingup(MjxEnv):
    """DM Control pendulum swing-up."""

    def __init__(self, config: PendulumConfig = PendulumConfig()):
        mj_model = mujoco.MjModel.from_xml_string(PENDULUM_XML)
        super().__init__(
            mj_model,
            n_substeps=1,
            action_repeat=config.action_repeat,
            episode_length=config.episode_length,
        )

    def _reset_data(self, key):
        qpos = jax.random.uniform(key, (1,), minval=-jnp.pi, maxval=jnp.pi)
        return self.make_data(qpos), {}

    # The pole rotates about y only: its xmat zz and xz entries are cos and sin of the hinge
    # angle. Reading them from qpos gives the post-integration state, as DMC does.
    def _observe(self, data, info):
        angle = data.qpos[0]
        return jnp.concatenate([jnp.stack([jnp.cos(angle), jnp.sin(angle)]), data.qvel])

    def _reward(self, data, action, info):
        upright = tolerance(jnp.cos(data.qpos[0]), bounds=(_COSINE_BOUND, 1.0))
        return upright, {"upright": upright}, jnp.zeros((), jnp.bool_), info
