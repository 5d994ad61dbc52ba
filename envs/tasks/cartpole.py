"""Cartpole balance and swing-up with DM Control's model and dense reward.

The MJCF is authored here after DM Control's ``cartpole.xml`` (cart on a rail, one pole,
slide force gear 10, RK4 at 0.01 s, contacts off). One change for MJX: the constraint
solver runs 1 iteration with 4 line-search steps (MuJoCo's defaults are 100 and 50). The
only constraint is the slider's soft limit, and on a GPU every solver-loop iteration costs
a kernel round: this makes a physics step 5x faster on an H100 (PERFORMANCE.md).

TD-MPC2 convention (so curves compare with its published ones): action repeat 2, rewards
summed over the repeat, 500 agent steps per episode (1000 control steps of 0.01 s), and
``steps`` counts agent steps. Per agent step the reward lies in [0, 2].

Observation (5): cart position, cos and sin of the pole angle, cart and pole velocity.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco

from envs.base import MjxEnv
from envs.rewards import tolerance

CARTPOLE_XML = """
<mujoco model="cartpole">
  <option timestep="0.01" integrator="RK4" iterations="1" ls_iterations="4">
    <flag contact="disable"/>
  </option>
  <default>
    <default class="pole">
      <joint type="hinge" axis="0 1 0" damping="2e-6"/>
      <geom type="capsule" fromto="0 0 0 0 0 1" size="0.045" mass="0.1" rgba="0.7 0.5 0.3 1"/>
    </default>
  </default>
  <worldbody>
    <light name="light" pos="0 0 6"/>
    <geom name="floor" pos="0 0 -0.05" size="4 4 0.2" type="plane" rgba="0.2 0.3 0.4 1"/>
    <geom name="rail1" type="capsule" pos="0 0.07 1" zaxis="1 0 0" size="0.02 2" rgba="0.3 0.3 0.3 1"/>
    <geom name="rail2" type="capsule" pos="0 -0.07 1" zaxis="1 0 0" size="0.02 2" rgba="0.3 0.3 0.3 1"/>
    <body name="cart" pos="0 0 1">
      <joint name="slider" type="slide" limited="true" axis="1 0 0" range="-1.8 1.8" solreflimit="0.08 1" damping="5e-4"/>
      <geom name="cart" type="box" size="0.2 0.15 0.1" mass="1" rgba="0.7 0.5 0.3 1"/>
      <body name="pole_1" childclass="pole">
        <joint name="hinge_1"/>
        <geom name="pole_1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide" joint="slider" gear="10" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


@dataclasses.dataclass(frozen=True)
class CartpoleConfig:
    """Overridable settings (``envs.make("cartpole-swingup", episode_length=100)``)."""

    episode_length: int = 500
    action_repeat: int = 2


class Cartpole(MjxEnv):
    """DM Control cartpole; ``swing_up`` starts hanging down, else near upright."""

    def __init__(self, swing_up: bool, config: CartpoleConfig = CartpoleConfig()):
        mj_model = mujoco.MjModel.from_xml_string(CARTPOLE_XML)
        super().__init__(
            mj_model,
            n_substeps=1,
            action_repeat=config.action_repeat,
            episode_length=config.episode_length,
        )
        self._swing_up = swing_up

    def _reset_data(self, key):
        key_slider, key_hinge, key_vel = jax.random.split(key, 3)
        if self._swing_up:
            slider = 0.01 * jax.random.normal(key_slider)
            hinge = jnp.pi + 0.01 * jax.random.normal(key_hinge)
        else:
            slider = jax.random.uniform(key_slider, minval=-0.1, maxval=0.1)
            hinge = jax.random.uniform(key_hinge, minval=-0.034, maxval=0.034)
        qpos = jnp.stack([slider, hinge])
        qvel = 0.01 * jax.random.normal(key_vel, (self.mj_model.nv,))
        return self.make_data(qpos, qvel), {}

    def _observe(self, data, info):
        angle = data.qpos[1]
        return jnp.concatenate([data.qpos[:1], jnp.stack([jnp.cos(angle), jnp.sin(angle)]), data.qvel])

    def _reward(self, data, action, info):
        # cos(hinge angle) equals the pole's xmat zz; qpos is after integration, as in DMC.
        pole_cos = jnp.cos(data.qpos[1])
        upright = (pole_cos + 1.0) / 2.0
        centered = (1.0 + tolerance(data.qpos[0], margin=2.0)) / 2.0
        small_control = (4.0 + tolerance(data.ctrl[0], margin=1.0, value_at_margin=0.0, sigmoid="quadratic")) / 5.0
        small_velocity = (1.0 + tolerance(data.qvel[1], margin=5.0)) / 2.0
        reward = upright * small_control * small_velocity * centered
        terms = {
            "upright": upright,
            "centered": centered,
            "small_control": small_control,
            "small_velocity": small_velocity,
        }
        return reward, terms, jnp.zeros((), jnp.bool_), info
