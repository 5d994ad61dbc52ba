"""The training pipeline end to end on CPU: learning, tracing, seeds, run dir, Ctrl-C.

One tiny TD-MPC2 job on cartpole-balance (2 seeds vmapped) is trained once per session
and inspected by several tests; the same job with GEM-MPC is trained once to compare.
"""

import json
import os
import signal
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from gem_mjx import config, run

TRAIN_ARGS = [
    "algo=tdmpc2", "preset=cpu", "task=cartpole-balance", "seeds=2", "num_envs=4", "steps=4000",
    "seed_steps=1000", "log_every=1000", "eval_every=4000", "eval_episodes=8", "capacity=20000",
    "progress=false",
]


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    cfg = config.load(TRAIN_ARGS + [f"run_dir={tmp_path_factory.mktemp('runs') / 'balance'}"])
    lowered = []  # names of the functions lowered to XLA while this run trains (cache hits included)

    def listen(event, duration, **kwargs):
        if event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
            lowered.append(kwargs.get("fun_name", ""))

    jax.monitoring.register_event_duration_secs_listener(listen)
    result = run.train(cfg, echo=lambda *_: None)
    LOWERED_DURING_TRAINING.extend(lowered)
    jax.monitoring.unregister_event_duration_listener(listen)
    return result


LOWERED_DURING_TRAINING: list[str] = []


def random_policy_returns(episodes=32):
    env = envs.make("cartpole-balance")
    batched = envs.wrap_for_training(env, episodes)

    @jax.jit
    def rollout(key):
        def body(carry, key):
            state, ret = carry
            action = jax.random.uniform(key, (episodes, env.action_size), minval=-1, maxval=1)
            state = batched.step(state, action)
            return (state, ret + state.reward), None

        state = batched.reset(jax.random.PRNGKey(1))
        (_, ret), _ = jax.lax.scan(body, (state, jnp.zeros(episodes)), jax.random.split(key, env.episode_length))
        return ret

    return np.asarray(rollout(jax.random.PRNGKey(2)))


def test_tiny_agent_beats_a_random_policy_on_cartpole_balance(trained):
    # A random policy lets the pole fall and swing: about 327 +- 64 (std over episodes) of
    # the 1000 a balanced pole earns. The final evaluation pools 2 seeds x 8 episodes; a
    # random policy's 16-episode mean has a standard error of std / 4, so requiring 6
    # standard errors above the random mean leaves chance out of it. After 4000 steps the
    # tiny model clears it (measured here: 428 and 500, mean 464, against 327 + 96 = 423).
    random = random_policy_returns()
    threshold = random.mean() + 6 * random.std() / np.sqrt(16)
    final = [r["eval/return"] for r in _records(trained) if r["step"] == trained.steps]
    assert len(final) == 2 and all(v is not None for v in final)
    assert np.mean(final) > threshold, (final, random.mean(), threshold)


@pytest.fixture(scope="session")
def trained_gem(tmp_path_factory):
    args = [a for a in TRAIN_ARGS if a != "algo=tdmpc2"] + ["algo=gem"]
    cfg = config.load(args + [f"run_dir={tmp_path_factory.mktemp('runs') / 'balance_gem'}"])
    return run.train(cfg, echo=lambda *_: None)


def test_gem_learns_cartpole_balance_at_least_as_well_as_tdmpc2(trained, trained_gem):
    # GEM-MPC issue: the same job, seeds and bar as the TD-MPC2 test above. Measured here:
    # gem 547 and 402 (mean 475) against tdmpc2's 428 and 500 (464). Over 8 seeds the two are
    # within noise of each other at 4000 steps (PERFORMANCE.md), so this pins that GEM-MPC
    # clears the bar and does not fall behind TD-MPC2 on these seeds.
    random = random_policy_returns()
    threshold = random.mean() + 6 * random.std() / np.sqrt(16)
    gem = [r["eval/return"] for r in _records(trained_gem) if r["step"] == trained_gem.steps]
    tdmpc2 = [r["eval/return"] for r in _records(trained) if r["step"] == trained.steps]
    assert len(gem) == 2 and all(v is not None for v in gem)
    assert np.mean(gem) > threshold, (gem, random.mean(), threshold)
    assert np.mean(gem) >= np.mean(tdmpc2), (gem, tdmpc2)


def test_gem_distills_only_real_plans(trained_gem):
    # The pretraining updates at the end of the seed phase see only random actions: no plan
    # to distill, so no gate rate; once the planner acts, both gates pass some targets.
    by_step = {r["step"]: r for r in _records(trained_gem) if r["seed"] == 0}
    assert by_step[1000]["train/updates"] == 1000
    assert by_step[1000]["gate/bc_rate"] is None and by_step[1000]["gate/reg_rate"] is None
    assert by_step[1000]["loss/pi_bc"] == 0.0 and by_step[1000]["loss/pi_reg"] == 0.0
    for step in (2000, 3000, 4000):
        assert 0.0 < by_step[step]["gate/bc_rate"] < 1.0 and 0.0 < by_step[step]["gate/reg_rate"] < 1.0
        assert by_step[step]["loss/pi_bc"] > 0.0


def _records(result):
    return [json.loads(line) for line in (result.run_dir / "metrics.jsonl").read_text().splitlines()]


def test_run_dir_holds_resolved_config_and_metrics(trained):
    cfg = config.load_file(trained.run_dir / "config.yaml")
    assert cfg == config.load(TRAIN_ARGS + [f"run_dir={trained.run_dir}"])
    records = _records(trained)
    assert {r["seed"] for r in records} == {0, 1}
    assert sorted({r["step"] for r in records}) == [1000, 2000, 3000, 4000]
    for key in ("step", "seed", "wall_s", "train/return", "loss/consistency", "loss/value", "loss/pi", "train/updates"):
        assert key in records[-1]
    # Updates: none in the seed phase, seed_steps pretraining updates at its end, then N * utd per step.
    by_step = {r["step"]: r for r in records if r["seed"] == 0}
    assert by_step[1000]["train/updates"] == 1000  # the pretraining updates, at the step that crosses 1000
    assert by_step[2000]["train/updates"] == 1000  # 250 scan steps x 4 envs x utd 1


def test_tdmpc2_metrics_are_those_recorded_before_the_gem_variants_landed(trained):
    # tests/data/tdmpc2_reference_metrics.json: this very run (TRAIN_ARGS) at commit 75d9545,
    # before the shared agent learned the GEM-MPC / PO-MPC / BMPC variants. The first log
    # point covers the seed phase and all 1000 pretraining updates: every number matches to
    # float32 rounding. After it, planning's discrete choices (top-k, Gumbel) amplify the
    # 1-ulp differences of a differently fused XLA graph (measured: grad_norm/world_model
    # 8.596366882 vs 8.596367836 at the first log point of a tiny run), so later points are
    # checked for the same metric keys only.
    reference = json.loads((Path(__file__).parent / "data" / "tdmpc2_reference_metrics.json").read_text())
    assert reference["args"] == TRAIN_ARGS
    got = _records(trained)
    assert len(got) == len(reference["records"])
    for want, have in zip(reference["records"], got):
        assert (want["step"], want["seed"]) == (have["step"], have["seed"])
        assert set(want) <= set(have)
        if want["step"] > 1000:
            continue
        for key, value in want.items():
            if value is None or isinstance(value, str):
                assert have[key] == value, key
            else:
                np.testing.assert_allclose(have[key], value, rtol=1e-5, atol=1e-7, err_msg=f"{key} at {want['step']}")


def test_chunk_is_compiled_once_across_calls(trained):
    chunks = trained.steps // trained.trainer.steps_per_chunk
    assert chunks >= 4
    assert sum("chunk" in name for name in LOWERED_DURING_TRAINING) == 1, LOWERED_DURING_TRAINING


def test_two_seeds_learn_different_parameters(trained):
    params = trained.carry.seeds.agent.params
    leaves = jax.tree.leaves(params)
    assert all(leaf.shape[0] == 2 for leaf in leaves)
    assert any(not np.allclose(np.asarray(leaf[0]), np.asarray(leaf[1])) for leaf in leaves)
    assert np.isfinite(np.concatenate([np.asarray(leaf).ravel() for leaf in leaves])).all()


def test_existing_run_dir_is_refused_before_any_work(trained):
    before = (trained.run_dir / "metrics.jsonl").read_bytes()
    cfg = config.load(TRAIN_ARGS + [f"run_dir={trained.run_dir}"])
    with pytest.raises(config.ConfigError, match="already exists"):
        run.train(cfg, echo=lambda *_: None)
    assert (trained.run_dir / "metrics.jsonl").read_bytes() == before


def test_sigint_stops_after_the_current_chunk_and_keeps_metrics(trained, tmp_path):
    cfg = config.load(TRAIN_ARGS + [f"run_dir={tmp_path / 'interrupted'}"])
    # Whatever handlers the process started with (a shell's background job starts with SIGINT
    # ignored, not with Python's default) must be back after the run.
    handlers_before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    result = run.train(cfg, echo=lambda *_: None,
                       on_chunk=lambda i: os.kill(os.getpid(), signal.SIGINT) if i == 0 else None)
    assert result.stopped and result.steps == 1000
    records = _records(result)
    assert [r["step"] for r in records] == [1000, 1000]  # the chunk (then a checkpoint, no extra evaluation)
    assert all(r.get("loss/value") is not None for r in records)
    assert (result.run_dir / "checkpoints" / "1000").is_dir()
    assert {s: signal.getsignal(s) for s in handlers_before} == handlers_before


def test_replay_that_cannot_fit_is_refused_with_its_size(tmp_path):
    cfg = config.load(["preset=tiny", "capacity=1e12", f"run_dir={tmp_path / 'huge'}"])
    with pytest.raises(config.ConfigError, match=r"need about .* GiB per device .* lower replay.capacity"):
        run.train(cfg, echo=lambda *_: None)
    assert not (tmp_path / "huge").exists()


def test_memory_figures_use_the_unit_they_fill():
    assert [run.format_bytes(n) for n in (3 * 2**30, 5.5 * 2**20, 2048, 12)] == ["3.00 GiB", "5.50 MiB", "2.00 KiB",
                                                                                "12 B"]


def test_replay_is_written_in_place_in_the_compiled_chunk(trained):
    """Donation and in-place writes: the compiled chunk never copies a replay-sized buffer
    (a copy per scan step would cost a full pass over the replay on every env step)."""
    import re

    carry = trained.carry
    shapes = {x.shape for x in jax.tree.leaves(carry.seeds.replay) if x.size >= 20000}
    assert shapes, "the replay's large leaves"
    pattern = re.compile(r"= \w+\[(%s)\]\S* copy(-start)?\(" % "|".join(",".join(map(str, s)) for s in shapes))
    hlo = trained.trainer.chunk.lower(carry).compile().as_text()
    copies = [line.strip()[:200] for line in hlo.splitlines() if pattern.search(line)]
    assert not copies, copies
