"""TD-MPC2's implicit world model: encoder, latent dynamics, reward, policies, Q ensembles.

All heads are one flax module with named methods; parameters form one tree
``{"encoder", "dynamics", "reward_head", "pi_head" | "pi_heads", "qs"}``. Target Q parameters
live beside it (same structure as ``params["qs"]``) and are used by passing them in place of
``params["qs"]``.

Networks that play the same role are stacked on a leading axis, so that one batched matmul
serves them all:

- policies: one ``pi_head`` when the variant has one policy (TD-MPC2, BMPC), else
  ``pi_heads`` with one row per role of ``policy_roles`` (``s``, ``reg``, ``bc``);
- Q: ``qs`` holds ``len(q_roles) * num_q`` heads, ``num_q`` consecutive heads per role
  (``Q_s`` first, then ``Q_bc``).

With ``termination`` (tasks that can end early, e.g. a fall) a ``termination_head`` predicts
from a latent the logit that the episode terminated on reaching it (TD-MPC2's episodic head).

Shapes: ``obs`` float[..., obs_dim], ``z`` float[..., latent], ``a`` float[..., action_dim];
Q logits are float[heads, ..., num_bins].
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
from gem_mjx.networks import MLP, Ensemble, NormedLinear, concat, simnorm_activation


class WorldModel(nn.Module):
    cfg: ModelConfig
    action_dim: int
    num_policies: int = 1
    num_q_groups: int = 1
    termination: bool = False

    def setup(self):
        c = self.cfg
        sim = simnorm_activation(c.simnorm_dim)
        enc_hidden = (c.enc_dim,) * max(c.num_enc_layers - 1, 1)
        dt = c.matmul_dtype
        self.encoder = MLP(enc_hidden, c.latent_dim, out_activation=sim, dtype=dt)
        self.dynamics = MLP((c.mlp_dim, c.mlp_dim), c.latent_dim, out_activation=sim, dtype=dt)
        self.reward_head = MLP((c.mlp_dim, c.mlp_dim), c.num_bins, zero_init_out=True, dtype=dt)
        if self.num_policies == 1:
            self.pi_head = policy_mlp(c, self.action_dim)
        else:
            self.pi_heads = Ensemble(self.num_policies, (c.mlp_dim, c.mlp_dim), 2 * self.action_dim, dtype=dt)
        self.qs = Ensemble(
            self.num_q_groups * c.num_q, (c.mlp_dim, c.mlp_dim), c.num_bins, dropout=c.dropout, zero_init_out=True,
            dtype=dt,
        )
        if self.termination:
            self.termination_head = MLP((c.mlp_dim, c.mlp_dim), 1, dtype=dt)

    def encode(self, obs):
        return self.encoder(obs)

    def next(self, z, a):
        return self.dynamics(concat(z, a))

    def reward(self, z, a):
        return self.reward_head(concat(z, a))

    def pi_raw(self, z):
        """Pre-squash (mean, log_std) of every policy: float[P, ..., A] each."""
        out = self.pi_head(z)[None] if self.num_policies == 1 else self.pi_heads(z)
        return split_policy_output(out, self.cfg)

    def q(self, z, a, train: bool = False):
        return self.qs(concat(z, a), train)

    def termination_logit(self, z):
        return self.termination_head(z)[..., 0]

    def __call__(self, obs, a):
        # Touches every head once so that `init` creates all parameters.
        z = self.encode(obs)
        heads = (self.next(z, a), self.reward(z, a), self.pi_raw(z), self.q(z, a))
        return heads + ((self.termination_logit(z),) if self.termination else ())


def policy_mlp(c: ModelConfig, action_dim: int) -> MLP:
    return MLP((c.mlp_dim, c.mlp_dim), 2 * action_dim, dtype=c.matmul_dtype)


def q_ensemble(c: ModelConfig, heads: int) -> Ensemble:
    return Ensemble(heads, (c.mlp_dim, c.mlp_dim), c.num_bins, dropout=c.dropout, zero_init_out=True,
                    dtype=c.matmul_dtype)


def split_policy_output(out, c: ModelConfig):
    mean, raw_log_std = jnp.split(out, 2, axis=-1)
    return mean, gm.log_std_bounded(raw_log_std, c.log_std_min, c.log_std_max)


@struct.dataclass
class PolicySample:
    """A tanh-squashed Gaussian policy sample and what the losses need of it."""

    action: jax.Array  # float[..., A], in (-1, 1)
    mean: jax.Array  # float[..., A], tanh of the Gaussian mean
    log_std: jax.Array  # float[..., A], pre-squash
    gaussian_mean: jax.Array  # float[..., A], pre-squash mean
    log_prob: jax.Array  # float[...], of the squashed sample
    scaled_entropy: jax.Array  # float[...], TD-MPC2's entropy term (see `sample_from`)
    gaussian_sample: jax.Array  # float[..., A], the pre-squash sample (atanh of action)


@dataclasses.dataclass(frozen=True)
class Model:
    """Pure functions over a parameter tree, built from a :class:`WorldModel`.

    ``policy_roles`` names the policy networks in parameter order (TD-MPC2: ``("s",)``;
    GEM-MPC: ``("s", "reg", "bc")``); ``q_roles`` names the Q ensembles (one per planning
    policy: ``("s",)``, ``("bc",)`` or ``("s", "bc")``).
    """

    cfg: ModelConfig
    obs_dim: int
    action_dim: int
    policy_roles: tuple[str, ...] = ("s",)
    q_roles: tuple[str, ...] = ("s",)
    termination: bool = False

    @property
    def module(self) -> WorldModel:
        return WorldModel(self.cfg, self.action_dim, len(self.policy_roles), len(self.q_roles), self.termination)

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

    def termination_logit(self, params, z):
        """float[...]: logit that the episode terminated on reaching latent z (needs ``termination``)."""
        return self._apply(params, WorldModel.termination_logit, z)

    def terminated(self, params, z):
        """float[...] 1.0 where the termination head predicts a termination (probability > 0.5), else 0.0."""
        return (self.termination_logit(params, z) > 0.0).astype(jnp.float32)

    # ------------------------------------------------------------------ Q ensembles

    def q_index(self, role: str) -> int:
        return self.q_roles.index(role)

    def q_logits(self, params, z, a, qs_params=None, dropout_key=None):
        """float[heads, ..., num_bins] of every Q head at the same (z, a); ``qs_params``
        replaces ``params["qs"]`` (target Qs); a ``dropout_key`` turns dropout on (training)."""
        if qs_params is not None:
            params = {**params, "qs": qs_params}
        train = dropout_key is not None
        rngs = {"dropout": dropout_key} if train else None
        return self._apply(params, WorldModel.q, z, a, train, rngs=rngs)

    def q_value(self, params, z, a, key, reduce: str, qs_params=None, dropout_key=None, role: str | None = None):
        """Scalar Q from two distinct randomly chosen heads of one ensemble (``role``, default
        the first): their ``"min"`` or ``"avg"``."""
        c = self.cfg
        if len(self.q_roles) == 1:
            logits = self.q_logits(params, z, a, qs_params, dropout_key)
        else:
            qs = params["qs"] if qs_params is None else qs_params
            g = self.q_index(role or self.q_roles[0])
            group = jax.tree.map(lambda x: x[g * c.num_q:(g + 1) * c.num_q], qs)
            logits = self._q_heads(group, c.num_q, z, a, dropout_key)
        heads = jax.random.choice(key, c.num_q, (2,), replace=False)
        values = gm.two_hot_inv(logits[heads], c.num_bins, c.vmin, c.vmax)
        return _reduce(values, reduce)

    def _q_heads(self, qs_params, heads: int, z, a, dropout_key=None):
        train = dropout_key is not None
        rngs = {"dropout": dropout_key} if train else None
        return q_ensemble(self.cfg, heads).apply({"params": qs_params}, concat(z, a), train, rngs=rngs)

    def q_pair(self, params, z, a, key, qs_params=None, dropout_key=None, roles=None):
        """Two random heads of each ensemble of ``roles`` (default all), each at its own
        action: float[G, 2, ...].

        ``a`` is float[G, ..., A] (ensemble g evaluated at ``a[g]``), ``z`` is shared. Only the
        2 chosen heads of each ensemble run (their parameters are gathered), as one batched
        computation over the G ensembles.
        """
        c = self.cfg
        roles = self.q_roles if roles is None else roles
        qs = params["qs"] if qs_params is None else qs_params
        heads = jax.random.choice(key, c.num_q, (2,), replace=False)
        groups = jnp.array([self.q_index(r) for r in roles])
        index = groups[:, None] * c.num_q + heads[None, :]  # [G, 2]
        chosen = jax.tree.map(lambda x: x[index], qs)  # leaves [G, 2, ...]
        keys = None if dropout_key is None else jax.random.split(dropout_key, len(roles))
        logits = jax.vmap(lambda p, ag, k: self._q_heads(p, 2, z, ag, k))(chosen, a, keys)
        return gm.two_hot_inv(logits, c.num_bins, c.vmin, c.vmax)

    def q_pair_at_actions(self, params, z, a, key, roles=None):
        """:meth:`q_pair` at N actions per latent: float[G, 2, N, ...] for z float[..., L] and
        a float[G, N, ..., A] (no dropout).

        Q's first layer is linear in concat(z, a), so its latent part ``z @ W_z`` runs once per
        latent and is shared by the N actions: the gates evaluate 1 + N actions per latent,
        and the latent part is 512 of the layer's 512 + A inputs. Same heads as ``q_pair`` for
        the same key; the rest of each head is the module's own layers.
        """
        c = self.cfg
        roles = self.q_roles if roles is None else roles
        heads = jax.random.choice(key, c.num_q, (2,), replace=False)
        groups = jnp.array([self.q_index(r) for r in roles])
        index = groups[:, None] * c.num_q + heads[None, :]  # [G, 2]
        chosen = jax.tree.map(lambda x: x[index], params["qs"]["VmapMLP_0"])  # leaves [G, 2, ...]
        lead = z.shape[:-1]
        flat_z = z.reshape(-1, z.shape[-1])
        flat_a = a.reshape(a.shape[:2] + (-1, a.shape[-1]))  # [G, N, M, A]
        head = lambda p, a_g: _q_head_shared_latent(p, flat_z, a_g, c)  # noqa: E731
        logits = jax.vmap(jax.vmap(head, in_axes=(0, None)), in_axes=(0, 0))(chosen, flat_a)  # [G, 2, N, M, bins]
        logits = logits.reshape(logits.shape[:3] + lead + (c.num_bins,))
        return gm.two_hot_inv(logits, c.num_bins, c.vmin, c.vmax)

    # ------------------------------------------------------------------ policies

    def policy_index(self, role: str) -> int:
        return self.policy_roles.index(role)

    def policy_dists(self, params, z):
        """Pre-squash (mean, log_std) of every policy at the same z: float[P, ..., A] each."""
        return self._apply(params, WorldModel.pi_raw, z)

    def policy_dists_of(self, params, z, indices):
        """Pre-squash (mean, log_std) of the policies ``indices`` only: float[len, ..., A] each
        (their parameters are gathered; the other heads do not run). Needs ``pi_heads``."""
        heads = jax.tree.map(lambda x: x[jnp.asarray(indices)], params["pi_heads"])
        out = Ensemble(len(indices), (self.cfg.mlp_dim, self.cfg.mlp_dim), 2 * self.action_dim,
                       dtype=self.cfg.matmul_dtype).apply(
            {"params": heads}, z)
        return split_policy_output(out, self.cfg)

    def policy_dist(self, params, z, index):
        """Pre-squash (mean, log_std) of policy ``index`` (an int or a traced int32 scalar)."""
        if len(self.policy_roles) == 1:
            mean, log_std = self.policy_dists(params, z)
            return mean[0], log_std[0]
        head = jax.tree.map(lambda x: x[index], params["pi_heads"]["VmapMLP_0"])
        out = policy_mlp(self.cfg, self.action_dim).apply({"params": head}, z)
        return split_policy_output(out, self.cfg)

    def sample_policy(self, params, z, key, role: str = "s") -> PolicySample:
        """Reparameterized sample of one tanh-Gaussian policy (default pi_s / TD-MPC2's prior)."""
        if len(self.policy_roles) == 1:
            mean, log_std = self.policy_dists(params, z)
            return self.sample_from(mean[0], log_std[0], key)
        return self.sample_from(*self.policy_dist(params, z, self.policy_index(role)), key)

    def sample_from(self, mean, log_std, key) -> PolicySample:
        """Reparameterized sample of the tanh-squashed N(mean, exp(log_std)).

        ``scaled_entropy`` follows TD-MPC2: minus the pre-squash Gaussian log-probability
        multiplied by the action dimension (TD-MPC2 writes it as ``-log_prob * entropy_scale``
        with ``entropy_scale = scaled_log_prob / log_prob``, which equals this).
        """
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
            gaussian_sample=sample,
        )


def _q_head_shared_latent(p, z, a, c: ModelConfig):
    """One Q head (its params ``p``) at z float[M, L] and each of a float[N, M, A]: logits
    float[N, M, bins]. The first Dense is split into its latent and action rows."""
    kernel, bias = p["NormedLinear_0"]["Dense_0"]["kernel"], p["NormedLinear_0"]["Dense_0"]["bias"]
    latent = z.shape[-1]
    low = None if c.matmul_dtype == "float32" else jnp.dtype(c.matmul_dtype)

    def matmul(x, w):
        if low is None:
            return x @ w
        return jnp.dot(x.astype(low), w.astype(low), preferred_element_type=jnp.float32)

    pre = matmul(z, kernel[:latent])[None] + matmul(a, kernel[latent:]) + bias  # [N, M, H]
    x = gm.mish(nn.LayerNorm(epsilon=1e-5).apply({"params": p["NormedLinear_0"]["LayerNorm_0"]}, pre))
    i = 1
    while f"NormedLinear_{i}" in p:
        x = NormedLinear(x.shape[-1], dtype=c.matmul_dtype).apply({"params": p[f"NormedLinear_{i}"]}, x)
        i += 1
    return MLP((), c.num_bins, dtype=c.matmul_dtype).apply({"params": {"Dense_0": p["Dense_0"]}}, x)


def _reduce(values, reduce: str):
    if reduce == "min":
        return jnp.min(values, axis=0)
    if reduce == "avg":
        return jnp.mean(values, axis=0)
    raise ValueError(f"unknown Q reduction '{reduce}'; valid: min, avg")


def param_count(params) -> int:
    return int(sum(x.size for x in jax.tree.leaves(params)))
