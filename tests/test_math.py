"""Each math function against a direct float64 numpy reference on random inputs."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gem_mjx import math as gm

RNG = np.random.default_rng(0)
NB, VMIN, VMAX = 101, -10.0, 10.0


def np_symlog(x):
    return np.sign(x) * np.log(1 + np.abs(x))


def np_two_hot(x, nb=NB, vmin=VMIN, vmax=VMAX):
    x = np.clip(np_symlog(np.asarray(x, np.float64)), vmin, vmax)
    size = (vmax - vmin) / (nb - 1)
    out = np.zeros(x.shape + (nb,))
    for idx in np.ndindex(x.shape):
        pos = (x[idx] - vmin) / size
        i = int(np.floor(pos))
        o = pos - i
        if i >= nb - 1:
            out[idx + (nb - 1,)] = 1.0
        else:
            out[idx + (i,)] += 1 - o
            out[idx + (i + 1,)] += o
    return out


def np_softmax(x):
    e = np.exp(x - x.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


def close(a, b, tol=1e-5):
    np.testing.assert_allclose(np.asarray(a, np.float64), b, rtol=tol, atol=tol)


def test_symlog_symexp():
    x = RNG.normal(scale=50, size=1000)
    close(gm.symlog(jnp.asarray(x, jnp.float32)), np_symlog(x))
    close(gm.symexp(gm.symlog(jnp.asarray(x, jnp.float32))), x, tol=1e-3)


def test_two_hot_matches_reference_and_round_trips():
    x = np.concatenate([RNG.normal(scale=30, size=300), [0.0, 1e6, -1e6, np.expm1(10.0)]])
    enc = np.asarray(gm.two_hot(jnp.asarray(x, jnp.float32), NB, VMIN, VMAX))
    close(enc, np_two_hot(x.astype(np.float32)), tol=1e-4)
    np.testing.assert_allclose(enc.sum(-1), 1.0, atol=1e-5)
    assert (enc >= 0).all() and ((enc > 0).sum(-1) <= 2).all()
    # The expectation of the two-hot weights recovers symlog(x) (within the clip range).
    centers = np.linspace(VMIN, VMAX, NB)
    close((enc * centers).sum(-1), np.clip(np_symlog(x), VMIN, VMAX), tol=1e-3)


def test_two_hot_inv_and_soft_ce():
    logits = RNG.normal(size=(64, NB))
    centers = np.linspace(VMIN, VMAX, NB)
    expected = (np_softmax(logits) * centers).sum(-1)
    expected = np.sign(expected) * np.expm1(np.abs(expected))
    close(gm.two_hot_inv(jnp.asarray(logits, jnp.float32), NB, VMIN, VMAX), expected, tol=1e-4)
    target = RNG.normal(scale=5, size=64)
    log_p = logits - np.log(np.exp(logits - logits.max(-1, keepdims=True)).sum(-1, keepdims=True)) - logits.max(-1, keepdims=True)
    ref = -(np_two_hot(target.astype(np.float32)) * log_p).sum(-1)
    close(gm.soft_ce(jnp.asarray(logits, jnp.float32), jnp.asarray(target, jnp.float32), NB, VMIN, VMAX), ref, tol=1e-4)


def test_simnorm_and_mish():
    x = RNG.normal(size=(5, 32))
    ref = np_softmax(x.reshape(5, 4, 8)).reshape(5, 32)
    close(gm.simnorm(jnp.asarray(x, jnp.float32), 8), ref)
    close(gm.mish(jnp.asarray(x, jnp.float32)), x * np.tanh(np.log1p(np.exp(x))))


def test_gaussian_logprob_squash_and_log_std():
    mean = RNG.normal(size=(7, 6))
    log_std = RNG.uniform(-3, 1, size=(7, 6))
    eps = RNG.normal(size=(7, 6))
    sample = mean + np.exp(log_std) * eps
    ref = (-0.5 * ((sample - mean) / np.exp(log_std)) ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
    lp = gm.gaussian_logprob(jnp.asarray(eps, jnp.float32), jnp.asarray(log_std, jnp.float32))
    close(lp, ref, tol=1e-4)
    m, s, lps = gm.squash(jnp.asarray(mean, jnp.float32), jnp.asarray(sample, jnp.float32), lp)
    close(m, np.tanh(mean))
    close(s, np.tanh(sample))
    close(lps, ref - np.log(np.maximum(1 - np.tanh(sample) ** 2, 0) + 1e-6).sum(-1), tol=1e-4)
    raw = RNG.normal(scale=3, size=100)
    out = gm.log_std_bounded(jnp.asarray(raw, jnp.float32), -10.0, 2.0)
    close(out, -10 + 0.5 * 12 * (np.tanh(raw) + 1), tol=1e-4)


def test_gaussian_kl_matches_monte_carlo_free_reference():
    mp, mq = RNG.normal(size=(10, 4)), RNG.normal(size=(10, 4))
    sp, sq = RNG.uniform(-2, 1, size=(10, 4)), RNG.uniform(-2, 1, size=(10, 4))
    vp, vq = np.exp(2 * sp), np.exp(2 * sq)
    ref = 0.5 * (np.log(vq / vp) + (vp + (mp - mq) ** 2) / vq - 1).sum(-1)
    got = gm.gaussian_kl(*(jnp.asarray(a, jnp.float32) for a in (mp, sp, mq, sq)))
    close(got, ref, tol=1e-4)
    close(gm.gaussian_kl(*(jnp.asarray(a, jnp.float32) for a in (mp, sp, mp, sp))), np.zeros(10))


@pytest.mark.parametrize("length, expected", [(500, 0.99), (1000, 0.995), (10, 0.95), (100, 0.95), (250, 0.98)])
def test_discount_heuristic(length, expected):
    frac = length / 5
    assert gm.discount_from_episode_length(length) == pytest.approx(min(max((frac - 1) / frac, 0.95), 0.995))
    assert gm.discount_from_episode_length(length) == pytest.approx(expected)


def test_seed_steps():
    assert gm.seed_steps(500) == 2500 and gm.seed_steps(100) == 1000


@pytest.mark.parametrize("q", [5, 50, 95])
def test_percentile_matches_numpy(q):
    x = RNG.normal(size=(37, 3))
    close(gm.percentile(jnp.asarray(x, jnp.float32), q), np.percentile(x, q, axis=0))


def test_gumbel_argmax_samples_softmax():
    logits = jnp.log(jnp.array([0.1, 0.6, 0.3]))
    keys = jax.random.split(jax.random.PRNGKey(0), 20000)
    idx = np.asarray(jax.vmap(lambda k: gm.gumbel_argmax(k, logits))(keys))
    freq = np.bincount(idx, minlength=3) / len(idx)
    np.testing.assert_allclose(freq, [0.1, 0.6, 0.3], atol=0.015)
