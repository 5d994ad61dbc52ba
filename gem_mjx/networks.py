"""Network building blocks (flax.linen), with TD-MPC2's layer semantics.

* ``NormedLinear``: Dense -> (Dropout) -> LayerNorm -> activation (Mish by default).
* ``MLP``: NormedLinear hidden layers (dropout only on the first), then either a plain Dense
  output (optionally zero-initialized) or a NormedLinear output with a given activation
  (SimNorm for the encoder and the dynamics).
* ``Ensemble``: ``nn.vmap`` of a module over a leading axis of independent parameters.

Weights are drawn from N(0, 0.02^2) and biases are zero (TD-MPC2's ``trunc_normal_(std=0.02)``
truncates at +-2 absolute, i.e. at 100 std: a plain normal).
"""

from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax.numpy as jnp

from gem_mjx.math import mish, simnorm

WEIGHT_INIT = nn.initializers.normal(stddev=0.02)


class NormedLinear(nn.Module):
    features: int
    dropout: float = 0.0
    activation: Callable = mish

    @nn.compact
    def __call__(self, x, train: bool = False):
        x = nn.Dense(self.features, kernel_init=WEIGHT_INIT)(x)
        if self.dropout > 0:
            x = nn.Dropout(self.dropout, deterministic=not train)(x)
        x = nn.LayerNorm(epsilon=1e-5)(x)
        return self.activation(x)


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int
    out_activation: Callable | None = None  # None: a plain Dense output layer
    dropout: float = 0.0
    zero_init_out: bool = False

    @nn.compact
    def __call__(self, x, train: bool = False):
        for i, width in enumerate(self.hidden):
            x = NormedLinear(width, dropout=self.dropout if i == 0 else 0.0)(x, train)
        if self.out_activation is not None:
            return NormedLinear(self.out, activation=self.out_activation)(x, train)
        kernel_init = nn.initializers.zeros if self.zero_init_out else WEIGHT_INIT
        return nn.Dense(self.out, kernel_init=kernel_init)(x)


def simnorm_activation(group_size: int) -> Callable:
    def activation(x):
        return simnorm(x, group_size)

    return activation


class Ensemble(nn.Module):
    """``size`` copies of ``MLP(**kwargs)`` with separate parameters; output [size, ...]."""

    size: int
    hidden: Sequence[int]
    out: int
    dropout: float = 0.0
    zero_init_out: bool = False

    @nn.compact
    def __call__(self, x, train: bool = False):
        vmapped = nn.vmap(
            MLP,
            variable_axes={"params": 0},
            split_rngs={"params": True, "dropout": True},
            in_axes=(None, None),
            out_axes=0,
            axis_size=self.size,
        )
        return vmapped(self.hidden, self.out, None, self.dropout, self.zero_init_out)(x, train)


def concat(*xs):
    return jnp.concatenate(xs, axis=-1)
