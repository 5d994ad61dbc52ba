"""Network building blocks (flax.linen), with TD-MPC2's layer semantics.

* ``NormedLinear``: Dense -> (Dropout) -> LayerNorm -> activation (Mish by default).
* ``MLP``: NormedLinear hidden layers (dropout only on the first), then either a plain Dense
  output (optionally zero-initialized) or a NormedLinear output with a given activation
  (SimNorm for the encoder and the dynamics).
* ``Ensemble``: ``nn.vmap`` of a module over a leading axis of independent parameters.

Every submodule is named, so that a parameter path says what it is: an MLP's layers are
``hidden_<i>`` and ``out``, a NormedLinear's are ``linear`` and ``norm``, an ensemble's
stacked MLP is ``members`` (its leaves carry the member axis first).

Weights are drawn from N(0, 0.02^2) and biases are zero (TD-MPC2's ``trunc_normal_(std=0.02)``
truncates at +-2 absolute, i.e. at 100 std: a plain normal).

``dtype="bfloat16"`` runs each Dense's matmul in bf16 (parameters stay float32, the product
accumulates in float32 on the GPU) and casts its output back to float32, so LayerNorm, the
activations and everything downstream (softmax, two-hot, KL, MPPI weights) stay float32.
"""

from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax.numpy as jnp

from gem_mjx.math import mish, simnorm

WEIGHT_INIT = nn.initializers.normal(stddev=0.02)


def dense(features: int, dtype: str, kernel_init=WEIGHT_INIT, name: str | None = None) -> Callable:
    layer = nn.Dense(features, kernel_init=kernel_init, dtype=None if dtype == "float32" else jnp.dtype(dtype),
                     name=name)
    return lambda x: layer(x).astype(jnp.float32)


class NormedLinear(nn.Module):
    features: int
    dropout: float = 0.0
    activation: Callable = mish
    dtype: str = "float32"  # of the matmul only

    @nn.compact
    def __call__(self, x, train: bool = False):
        x = dense(self.features, self.dtype, name="linear")(x)
        if self.dropout > 0:
            x = nn.Dropout(self.dropout, deterministic=not train)(x)
        x = nn.LayerNorm(epsilon=1e-5, name="norm")(x)
        return self.activation(x)


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int
    out_activation: Callable | None = None  # None: a plain Dense output layer
    dropout: float = 0.0
    zero_init_out: bool = False
    dtype: str = "float32"

    @nn.compact
    def __call__(self, x, train: bool = False):
        for i, width in enumerate(self.hidden):
            x = NormedLinear(width, dropout=self.dropout if i == 0 else 0.0, dtype=self.dtype,
                             name=f"hidden_{i}")(x, train)
        if self.out_activation is not None:
            return NormedLinear(self.out, activation=self.out_activation, dtype=self.dtype, name="out")(x, train)
        kernel_init = nn.initializers.zeros if self.zero_init_out else WEIGHT_INIT
        return dense(self.out, self.dtype, kernel_init, name="out")(x)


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
    dtype: str = "float32"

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
        return vmapped(self.hidden, self.out, None, self.dropout, self.zero_init_out, self.dtype,
                       name="members")(x, train)


def concat(*xs):
    return jnp.concatenate(xs, axis=-1)
