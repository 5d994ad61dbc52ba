"""Seed sweeps: seed i of a sweep is the single run with that seed; a sweep sharded over two
(forced host) devices equals the same sweep on one; a seed forced to diverge is frozen and
reported while the others go on exactly as without it.

The runs train in two subprocesses at once (tests/helpers/sweep_run.py): one sees two host
devices (``--xla_force_host_platform_device_count=2``), the other one.
"""

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from gem_mjx import config, train
from gem_mjx.host import loop, resources
from gem_mjx.host import run_dir as run_dir_lib

# Trains, compiles many programs or starts subprocesses: outside the fast loop (-m "not slow").
pytestmark = pytest.mark.slow

HELPER = Path(__file__).parent / "helpers" / "sweep_run.py"
SWEEP = ["seeds=4", "seed=5"]


def _run(out: Path, runs: list[dict], devices: int) -> dict:
    flags = os.environ.get("XLA_FLAGS", "")  # the suite's FAST_COMPILE (conftest.py), and the devices
    if devices > 1:
        flags += f" --xla_force_host_platform_device_count={devices}"
    env = {**os.environ, "XLA_FLAGS": flags.strip()}
    done = subprocess.run([sys.executable, str(HELPER), str(out), json.dumps(runs)], capture_output=True,
                          text=True, env=env, timeout=1800)
    assert done.returncode == 0, done.stderr[-3000:]
    return {r["name"]: r for r in map(json.loads, (l for l in done.stdout.splitlines() if l.startswith("{")))}


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweeps")
    # The sharded sweep is compared with "sweep", the same sweep in the one-device process.
    jobs = [
        ([{"name": "sharded", "args": SWEEP + ["devices=2"]}], 2),
        ([{"name": "sweep", "args": SWEEP}, {"name": "single", "args": ["seeds=1", "seed=7"]},
          {"name": "poisoned", "args": SWEEP, "poison": 1}], 1),
    ]
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda job: _run(out, *job), jobs))
    return {**results[0], **results[1]}


def _records(result) -> dict[int, list[dict]]:
    by_seed: dict[int, list[dict]] = {}
    for line in (Path(result["run_dir"]) / "metrics.jsonl").read_text().splitlines():
        record = json.loads(line)
        for key in run_dir_lib.TIMING_KEYS:  # timings and memory, not results
            record.pop(key, None)
        by_seed.setdefault(record["seed"], []).append(record)
    return by_seed


def _assert_same_records(a: list[dict], b: list[dict], rtol: float, atol: float = 1e-6, until=None) -> None:
    assert [r["step"] for r in a] == [r["step"] for r in b]
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        if until is not None and ra["step"] > until:
            continue
        for key in ra:
            if isinstance(ra[key], float):
                np.testing.assert_allclose(ra[key], rb[key], rtol=rtol, atol=atol, err_msg=f"{key} at {ra['step']}")
            else:
                assert ra[key] == rb[key], key


def _assert_same_run(a: list[dict], b: list[dict]) -> None:
    """The same per-seed computation, batched differently (S seeds per vmap instead of S'):
    equal to float32 round-off through the seed phase and its 100 pretraining updates.
    Not bitwise: XLA's reductions are not batch-size invariant (on this CPU a sum over an
    11-bin softmax differs in the last bit between [4, 128, 11] and [2, 128, 11]). Once the
    planner acts (the evaluation at step 100, training after it), physics and training
    amplify those bits and the curves part like reruns on different hardware: 8% apart in
    the first evaluation return here. Only shapes and steps are compared from there on."""
    a = [{k: v for k, v in r.items() if k not in ("eval/return", "seed")} for r in a]
    b = [{k: v for k, v in r.items() if k not in ("eval/return", "seed")} for r in b]
    _assert_same_records(a, b, rtol=1e-5, until=100)


def test_seed_i_of_a_sweep_reproduces_the_single_run_with_that_seed(sweeps):
    sweep, single = _records(sweeps["sweep"]), _records(sweeps["single"])
    assert sorted(sweep) == [5, 6, 7, 8] and sorted(single) == [7]
    assert any(r.get("loss/value") is not None for r in single[7])  # it trained
    assert any(r.get("eval/return") is not None for r in single[7])
    # Seed 7 is index 2 of the sweep (base 5); the other seeds are other runs.
    _assert_same_run(sweep[7], single[7])
    with pytest.raises(AssertionError):
        _assert_same_run(sweep[6], single[7])


def test_a_sweep_sharded_over_two_devices_equals_it_on_one(sweeps):
    sharded, single_device = sweeps["sharded"], sweeps["sweep"]
    assert sharded["devices"] == 2 and single_device["devices"] == 1
    a, b = _records(sharded), _records(single_device)
    assert sorted(a) == sorted(b) == [5, 6, 7, 8]
    for seed in a:
        _assert_same_run(a[seed], b[seed])
    assert any("2 cpu device(s)" in m for m in sharded["messages"])


def test_a_diverging_seed_is_frozen_and_reported_while_the_others_continue(sweeps):
    poisoned, clean = sweeps["poisoned"], sweeps["sweep"]
    # Frozen at the first scan step with gradient updates (the seed phase is 100 steps).
    assert list(poisoned["frozen"]) == ["1"]
    frozen = poisoned["frozen"]["1"]
    assert frozen["step"] == 98 and frozen["cause"].startswith("loss/"), frozen
    assert any(m.startswith(f"seed 6 froze at step 98: {frozen['cause']} went non-finite") for m in poisoned["messages"])
    assert "frozen seeds: [6]" in poisoned["messages"][-1]
    # The other seeds are untouched: the same numbers as the sweep without the fault.
    records, reference = _records(poisoned), _records(clean)
    for seed in (5, 7, 8):
        _assert_same_records(records[seed], reference[seed], rtol=0)
    for i in (0, 2, 3):
        np.testing.assert_array_equal(poisoned["params"][i], clean["params"][i])
    # The frozen seed keeps its last finite parameters; its later records say so.
    assert np.isfinite(poisoned["params"][1]).all()
    after = [r for r in records[6] if r["step"] > 98]
    assert after and all(r["frozen"] and r["frozen_cause"] == frozen["cause"] and r.get("loss/value") is None
                         for r in after)
    summary = json.loads((Path(poisoned["run_dir"]) / "summary.json").read_text())
    assert [s["frozen"] for s in summary["seeds"]] == [False, True, False, False]
    assert summary["seeds"][1]["frozen_step"] == 98


def test_seeds_not_a_multiple_of_the_devices_is_refused_with_choices():
    cfg = config.load(["preset=tiny", "seeds=3", "devices=1"])
    assert train.seed_mesh(cfg).devices.size == 1
    with pytest.raises(config.ConfigError, match=r"train.devices=2 but only 1 cpu device"):
        train.seed_mesh(config.load(["preset=tiny", "seeds=4", "devices=2"]))


def test_a_sweep_that_cannot_fit_is_refused_before_anything_is_written(tmp_path):
    # h1-stand: its reset traces in a third of the time of preset=tiny's humanoid-walk.
    cfg = config.load(["preset=tiny", "task=h1-stand", "capacity=1e9", "seeds=8", f"run_dir={tmp_path / 'huge'}"])
    with pytest.raises(config.ConfigError, match=r"8 seed\(s\) need about .* GiB per device but .* free on cpu;"
                                                 r" choose .*, or lower replay.capacity \(replay is .* per seed\)"):
        loop.train(cfg, echo=lambda *_: None)
    assert not (tmp_path / "huge").exists()


def test_memory_estimate_counts_the_whole_carry():
    # cartpole-balance: its init compiles in a fraction of humanoid-walk's (preset=tiny's task).
    cfg = config.load(["preset=tiny", "task=cartpole-balance", "seeds=2"])
    trainer = train.make_train(cfg, train.make_env(cfg))
    parts = resources.estimate_memory(trainer)
    carry = trainer.init(0)
    import jax
    nbytes = lambda tree: sum(x.nbytes for x in jax.tree.leaves(tree)) // 2  # noqa: E731
    assert parts["replay"] == nbytes(carry.seeds.replay)
    assert parts["networks + optimizer"] == nbytes(carry.seeds.agent)
    assert parts["envs + warm starts"] == nbytes((carry.seeds.env_state, carry.seeds.plan_mean))
    # Everything in the carry but the keys and health flags is in the three parts.
    carried = parts["replay"] + parts["networks + optimizer"] + parts["envs + warm starts"]
    assert 0 <= nbytes(carry.seeds) - carried < 64, parts
    assert parts["workspace (approx.)"] > 0
