"""TD-MPC2's implicit world model: encoder, latent dynamics, reward, policy prior, Q ensemble.

All heads are one flax module with named methods; parameters form one tree
``{"encoder", "dynamics", "reward_head", "pi_head", "qs"}``. Target Q parameters live beside it (same
structure as ``params["qs"]``) and are used by passing them in place of ``params["qs"]``.

Shapes: ``obs`` float[..., obs_dim], ``z`` float[..., latent], ``a`` float[..., action_dim];
Q logits are float[num_q, ..., num_bins].
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from gem_mjx import math as gm
from gem_mjx.config import ModelConfig
from gem_mjx.networks import MLP, Ensemble, concat, simnorm_activation


class WorldModel(nn.Module):
    cfg: ModelConfig
    action_dim: int

    def setup(self):
        c = self.cfg
        sim = simnorm_activation(c.simnorm_dim)
        enc_hidden = (c.enc_dim,) * max(c.num_enc_layers - 1, 1)
        self.encoder = MLP(enc_hidden, c.latent_dim, out_activation=sim)
        self.dynamics = MLP((c.mlp_dim, c.mlp_dim), c.latent_dim, out_activation=sim)
        self.reward_head = MLP((c.mlp_dim, c.mlp_dim), c.num_bins, zero_init_out=True)
        self.pi_head = MLP((c.mlp_dim, c.mlp_dim), 2 * self.action_dim)
        self.qs = Ensemble(c.num_q, (c.mlp_dim, c.mlp_dim), c.num_bins, dropout=c.dropout, zero_init_out=True)

    def encode(self, obs):
        return self.encoder(obs)

    def next(self, z, a):
        return self.dynamics(concat(z, a))

    def reward(self, z, a):
        return self.reward_head(concat(z, a))

    def pi_raw(self, z):
        mean, raw_log_std = jnp.split(self.pi_head(z), 2, axis=-1)
        return mean, gm.log_std_bounded(raw_log_std, self.cfg.log_std_min, self.cfg.log_std_max)

    def q(self, z, a, train: bool = False):
        return self.qs(concat(z, a), train)

    def __call__(self, obs, a):
        # Touches every head once so that `init` creates all parameters.
        z = self.encode(obs)
        return self.next(z, a), self.reward(z, a), self.pi_raw(z), self.q(z, a)


@struct.dataclass
class PolicySample:
    """A tanh-squashed Gaussian policy sample and what the losses need of it."""

    action: jax.Array  # float[..., A], in (-1, 1)
    mean: jax.Array  # float[..., A], tanh of the Gaussian mean
    log_std: jax.Array  # float[..., A], pre-squash
    gaussian_mean: jax.Array  # float[..., A], pre-squash mean
    log_prob: jax.Array  # float[...], of the squashed sample
    scaled_entropy: jax.Array  # float[...], TD-MPC2's entropy term (see `sample_policy`)


@dataclasses.dataclass(frozen=True)
class Model:
    """Pure functions over a parameter tree, built from a :class:`WorldModel`."""

    cfg: ModelConfig
    obs_dim: int
    action_dim: int

    @property
    def module(self) -> WorldModel:
        return WorldModel(self.cfg, self.action_dim)

    def init(self, key) -> dict[str, Any]:
        variables = self.module.init(
            {"params": key}, jnp.zeros((1, self.obs_dim)), jnp.zeros((1, self.action_dim))
        )
        return dict(variables["params"])

    def _apply(self, params, method, *args, rngs=None):
        return self.module.apply({"params": params}, *args, method=method, rngs=rngs)

    def encode(self, params, obs):
        return self._apply(params, WorldModel.encode, obs)

    def next(self, params, z, a):
        return self._apply(params, WorldModel.next, z, a)

    def reward_logits(self, params, z, a):
        return self._apply(params, WorldModel.reward, z, a)

    def reward(self, params, z, a):
        c = self.cfg
        return gm.two_hot_inv(self.reward_logits(params, z, a), c.num_bins, c.vmin, c.vmax)

    def q_logits(self, params, z, a, qs_params=None, dropout_key=None):
        """float[num_q, ..., num_bins]; ``qs_params`` replaces ``params["qs"]`` (target Qs);
        a ``dropout_key`` turns dropout on (training)."""
        if qs_params is not None:
            params = {**params, "qs": qs_params}
        train = dropout_key is not None
        rngs = {"dropout": dropout_key} if train else None
        return self._apply(params, WorldModel.q, z, a, train, rngs=rngs)

    def q_value(self, params, z, a, key, reduce: str, qs_params=None, dropout_key=None):
        """Scalar Q from two distinct randomly chosen heads: their ``"min"`` or ``"avg"``."""
        c = self.cfg
        logits = self.q_logits(params, z, a, qs_params, dropout_key)
        heads = jax.random.choice(key, c.num_q, (2,), replace=False)
        values = gm.two_hot_inv(logits[heads], c.num_bins, c.vmin, c.vmax)
        if reduce == "min":
            return jnp.min(values, axis=0)
        if reduce == "avg":
            return jnp.mean(values, axis=0)
        raise ValueError(f"unknown Q reduction '{reduce}'; valid: min, avg")

    def sample_policy(self, params, z, key) -> PolicySample:
        """Reparameterized sample of the tanh-Gaussian policy prior.

        ``scaled_entropy`` follows TD-MPC2: minus the pre-squash Gaussian log-probability
        multiplied by the action dimension (TD-MPC2 writes it as ``-log_prob * entropy_scale``
        with ``entropy_scale = scaled_log_prob / log_prob``, which equals this).
        """
        mean, log_std = self._apply(params, WorldModel.pi_raw, z)
        eps = jax.random.normal(key, mean.shape)
        gaussian_log_prob = gm.gaussian_logprob(eps, log_std)
        sample = mean + eps * jnp.exp(log_std)
        squashed_mean, action, log_prob = gm.squash(mean, sample, gaussian_log_prob)
        return PolicySample(
            action=action,
            mean=squashed_mean,
            log_std=log_std,
            gaussian_mean=mean,
            log_prob=log_prob,
            scaled_entropy=-gaussian_log_prob * self.action_dim,
        )


def param_count(params) -> int:
    return int(sum(x.size for x in jax.tree.leaves(params)))
