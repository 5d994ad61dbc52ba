"""The value range the rewards allow (against a direct float64 computation on random rewards
and discounts) and the excursions found in logged records (against a direct scan), restored
from a checkpoint's list as if never interrupted."""

import math

import numpy as np
import pytest

from gem_mjx import config
from gem_mjx.host import value_range as vr

RNG = np.random.default_rng(0)


def test_range_is_the_discounted_sum_of_the_extreme_rewards():
    for _ in range(50):
        lo, hi = np.sort(RNG.uniform(-3, 3, 2))
        discount = RNG.uniform(0.5, 0.999)
        allowed = vr.value_range((lo, hi), discount)
        # the geometric series of the extreme rewards, and 0 for an episode that ends at once
        terms = discount ** np.arange(200_000, dtype=np.float64)
        assert allowed.low == pytest.approx(min(0.0, lo) * terms.sum(), rel=1e-9)
        assert allowed.high == pytest.approx(max(0.0, hi) * terms.sum(), rel=1e-9)
        assert allowed.slack == pytest.approx(0.01 * max(abs(allowed.low), abs(allowed.high)))
    unbounded = vr.value_range((-math.inf, 20.0), 0.995)  # h1hand-reach's rewards
    assert unbounded.low == -math.inf and unbounded.high == pytest.approx(4000.0)
    assert unbounded.slack == pytest.approx(40.0) and unbounded.allows("value/q", -1e9)
    with pytest.raises(ValueError, match=r"discount must be in \[0, 1\), got 1.0"):
        vr.value_range((0.0, 1.0), 1.0)


def test_a_kl_regularized_q_s_has_no_lower_end_but_q_bc_keeps_it():
    allowed = vr.value_range((0.0, 1.0), 0.995, kl_regularized=True)
    assert allowed.allows("value/q", -500.0) and allowed.allows("plan/value_s", -500.0)
    assert not allowed.allows("value/q_data_bc", -500.0) and not allowed.allows("value/q", 203.0)
    assert allowed.allows("value/q", 201.9)  # within the 1% slack
    assert vr.is_kl_regularized(config.load(["algo=gem"])) and vr.is_kl_regularized(config.load(["algo=pompc"]))
    assert not vr.is_kl_regularized(config.load(["algo=tdmpc2"])) and not vr.is_kl_regularized(config.load(["algo=bmpc"]))
    assert not vr.is_kl_regularized(config.load(["algo=gem", "kl_coef=0"]))


def _random_records(steps=30, seeds=3):
    records = []
    for t in range(steps):
        for s in range(seeds):
            record = {"step": 100 * (t + 1), "seed": 7 + s}
            for metric in vr.VALUE_METRICS:
                draw = RNG.uniform()
                if draw < 0.1:
                    record[metric] = None  # a frozen seed's or an empty window's
                elif draw < 0.55:  # present in a record or not, as the algorithms log
                    record[metric] = float(RNG.normal(100.0, 60.0))
            records.append(record)
    return records


def _direct_excursions(records, low, high, slack, soft):
    out = {}
    for record in records:
        for metric in vr.VALUE_METRICS:
            value = record.get(metric)
            if value is None:
                continue
            metric_low = -np.inf if soft and metric not in vr.REWARD_ONLY_METRICS else low
            distance = max(metric_low - value, value - high)
            if distance > slack:
                key = (record["seed"], metric)
                if key not in out:
                    out[key] = [record["step"], value, value, distance]
                elif distance > out[key][3]:
                    out[key][2:] = [value, distance]
    return out


@pytest.mark.parametrize("soft", [False, True])
def test_excursions_are_each_seeds_first_and_farthest_value_outside(soft):
    records = _random_records()
    allowed = vr.value_range((0.0, 1.0), 0.99, kl_regularized=soft)  # [0, 100], 1 of slack
    found = {(e["seed"], e["metric"]): [e["first_step"], e["first_value"], e["worst_value"]]
             for e in vr.excursions(records, allowed)}
    direct = {k: v[:3] for k, v in _direct_excursions(records, 0.0, 100.0, 1.0, soft).items()}
    assert found.keys() == direct.keys() and len(found) > 10
    for key in found:
        np.testing.assert_allclose(found[key], direct[key], rtol=1e-12)


def test_a_restored_watch_goes_on_as_if_never_interrupted():
    records = _random_records()
    allowed = vr.value_range((0.0, 1.0), 0.99)
    whole = vr.excursions(records, allowed)
    first = vr.ValueWatch(allowed)
    new_first = first.update(records[:40])
    restored = vr.ValueWatch(allowed, first.as_list())  # the checkpoint's list (JSON-like dicts)
    new_second = restored.update(records[40:])
    assert restored.as_list() == whole
    # each excursion is new (warned) exactly once, in the part where it first happened
    assert sorted((e.seed, e.metric) for e in new_first + new_second) == sorted((e["seed"], e["metric"]) for e in whole)
    warning = restored.warning(new_second[0]) if new_second else first.warning(new_first[0])
    assert warning.startswith("warning: seed ") and "outside [0, 100], what rewards in [0, 1] per step allow" in warning
