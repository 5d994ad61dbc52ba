"""The train loop (train.py, schedule.py, host/loop.py) end to end on CPU: learning, tracing,
seeds, run dir, Ctrl-C, the seed phase's length.

One tiny TD-MPC2 job on cartpole-balance (``preset=tiny``, 3 seeds vmapped, 2000 steps: the
seed phase with its pretraining updates, then one chunk of regular updates) is trained once
per session and inspected by several tests; a GEM-MPC job (``preset=cpu``, one seed, 8000
steps) checks learning. That job's cost is running its code, not compiling it, so it trains
in a subprocess at XLA's default optimization level: compiled at the suite's -O0, a compile
and four 1000-step chunks of it did not finish in 20 min, against 17 at the default level
(two such processes at once on the 2-core CPU, 2026-12-22).

Learning is checked on the mean over seeds against a bar set from 8-seed runs of that very
job (2-core CPU, 2026-12-15, and with the gates' shared-latent Q 2026-12-20, `gem-mjx train
... seeds=8`, the settings below): a rerun on another machine is a rerun with other seeds
(CPU numerics differ in the last bits, and training amplifies them), so the bar sits several
seed-to-seed standard deviations below the measured mean, and far above what a random policy
scores. TD-MPC2's learning is not
checked here: at the few thousand steps this suite can afford, its 8-seed mean (420, std 71
at 4000 steps) is too close to a random policy's (327) for any bar to hold several standard
errors on both sides;
its update is guarded by the first log point below instead.
"""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import optimized_env

import envs
from gem_mjx import config, schedule
from gem_mjx.host import loop as run
from gem_mjx.host import resources, trainers

# The tests that train are outside the fast loop (-m "not slow").
SLOW = pytest.mark.slow

TRAIN_ARGS = [
    "algo=tdmpc2", "preset=tiny", "task=cartpole-balance", "seeds=3", "num_envs=4", "steps=2000",
    "seed_steps=1000", "log_every=1000", "eval_every=2000", "eval_episodes=8", "capacity=20000",
    "progress=false",
]
SEEDS = 3
# kl_coef=1.0 and the episode-length discount: the settings the bar below was calibrated on
# (8 seeds, std 75); on today's defaults (lambda 0.16, discount 0.99) the job's spread doubles.
GEM_ARGS = [
    "algo=gem", "preset=cpu", "task=cartpole-balance", "seeds=1", "num_envs=4", "steps=8000",
    "seed_steps=1000", "log_every=1000", "eval_every=8000", "eval_episodes=8", "capacity=20000",
    "kl_coef=1.0", "discount=none", "progress=false",
]
GEM_SEEDS = 1


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    cfg = config.load(TRAIN_ARGS + [f"run_dir={tmp_path_factory.mktemp('runs') / 'balance'}"])
    lowered = []  # names of the functions lowered to XLA while this run trains (cache hits included)
    trainers.clear()  # its chunk is lowered here, not reused from an earlier job of this process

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


def _final_returns(records, steps, seeds):
    final = [r["eval/return"] for r in records if r["step"] == steps]
    assert len(final) == seeds and all(v is not None for v in final)
    return final


def _assert_learned(final, bar, spread):
    """The mean over seeds clears ``bar``; ``spread`` is the seed-to-seed std of the 8-seed run
    the bar came from. The bar must also be far above a random policy's pooled mean."""
    random = random_policy_returns()
    random_se = random.std() / np.sqrt(len(final) * 8)  # the final evaluation pools seeds x 8 episodes
    assert bar > random.mean() + 4 * random_se, (bar, random.mean(), random_se)
    assert np.mean(final) > bar, (final, bar, f"seed-to-seed std about {spread}")


@pytest.fixture(scope="session")
def trained_gem(tmp_path_factory):
    """The metrics records of the GEM-MPC job, trained by `gem-mjx train` at XLA's default level."""
    run_dir = tmp_path_factory.mktemp("runs") / "balance_gem"
    env = {**optimized_env(), "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir or ""}
    done = subprocess.run([sys.executable, "-m", "gem_mjx.cli", "train", *GEM_ARGS, f"run_dir={run_dir}"],
                          capture_output=True, text=True, env=env, timeout=3600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@SLOW
def test_every_metric_a_job_logs_is_registered(trained, trained_gem):
    from gem_mjx import metrics

    records = [json.loads(line) for line in (trained.run_dir / "metrics.jsonl").read_text().splitlines()]
    logged = {k for r in records + trained_gem for k in r}
    assert {k for k in logged if not metrics.is_registered(k)} == set()


@SLOW
def test_tiny_gem_learns_cartpole_balance(trained_gem):
    # A random policy lets the pole fall and swing: about 327 +- 64 (std over episodes) of the
    # 1000 a balanced pole earns. 8 seeds of this job at 8000 steps, with the gates'
    # shared-latent Q (the default since 2026-12-21): 641, 706, 780, 622, 534, 632, 623, 712
    # (mean 656, std 75; docs/results/runs/cartpole-balance-gem-cpu-tiny-shared-latent-q-8-seeds),
    # without it 623 (std 55). One seed (half the CPU time of two, most of this suite's longest
    # job): the bar of 430 is 3.0 seed-to-seed stds below 656 (under a normal spread, a false alarm
    # about once in 800 runs) and 4.5 of a random policy's standard errors (8 episodes) above 327.
    # On the settings GEM-MPC now defaults to (the JAX stack's: discount 0.99, summed KL), 8 seeds
    # score 615 with std 147, one of them at 324 (docs/results/runs/cartpole-balance-gem-cpu-tiny-
    # source-settings-8-seeds): the bar would be only 1.3 stds below, so the job keeps the
    # calibrated settings (GEM_ARGS).
    _assert_learned(_final_returns(trained_gem, 8000, GEM_SEEDS), bar=430.0, spread=75)


@SLOW
def test_gem_distills_only_real_plans(trained_gem):
    # The pretraining updates at the end of the seed phase see only random actions: no plan
    # to distill, so no gate rate; once the planner acts, both gates pass some targets.
    by_step = {r["step"]: r for r in trained_gem if r["seed"] == 0}
    assert by_step[1000]["train/updates"] == 1000
    assert by_step[1000]["gate/bc_rate"] is None and by_step[1000]["gate/reg_rate"] is None
    assert by_step[1000]["loss/pi_bc"] == 0.0 and by_step[1000]["loss/pi_reg"] == 0.0
    for step in (2000, 4000, 8000):
        assert 0.0 < by_step[step]["gate/bc_rate"] < 1.0 and 0.0 < by_step[step]["gate/reg_rate"] < 1.0
        assert by_step[step]["loss/pi_bc"] > 0.0


def _records(result):
    return [json.loads(line) for line in (result.run_dir / "metrics.jsonl").read_text().splitlines()]


@SLOW
def test_run_dir_holds_resolved_config_and_metrics(trained):
    cfg = config.load_file(trained.run_dir / "config.yaml")
    assert cfg == config.load(TRAIN_ARGS + [f"run_dir={trained.run_dir}"])
    records = _records(trained)
    assert {r["seed"] for r in records} == set(range(SEEDS))
    assert sorted({r["step"] for r in records}) == [1000, 2000]
    for key in ("step", "seed", "wall_s", "train/return", "loss/consistency", "loss/value", "loss/pi", "train/updates",
                "grad_norm/pi_s", "grad_norm/world_model"):
        assert key in records[-1]
    # Updates: none in the seed phase, seed_steps pretraining updates at its end, then N * utd per step.
    by_step = {r["step"]: r for r in records if r["seed"] == 0}
    assert by_step[1000]["train/updates"] == 1000  # the pretraining updates, at the step that crosses 1000
    assert by_step[2000]["train/updates"] == 1000  # 250 scan steps x 4 envs x utd 1


# Relative tolerance of the recorded first log point. These are means over the seed phase's
# 1000 random steps and the 1000 pretraining updates. Compiled for other instruction sets
# (XLA_FLAGS=--xla_cpu_max_isa=AVX2 and =SSE4_2) at the suite's -O0, the same run gave the same
# numbers (the data file's "tolerance_check"); at the default level, with preset=cpu, they moved
# by up to 2.8% (2026-12-18). The tolerance leaves room for other CPUs' matmul kernels; the
# policy's spread moves more and is left out of the file. Re-record with
# tests/helpers/record_tdmpc2_reference.py.
REFERENCE_RTOL = 0.1


@SLOW
def test_tdmpc2_first_log_point_matches_the_recorded_run(trained):
    # tests/data/tdmpc2_reference_metrics.json: this very run (TRAIN_ARGS), first log point
    # (seed phase + pretraining) of every seed, re-recorded on purpose when TD-MPC2's path
    # changes (last: its entropy with the tanh Jacobian, HumanoidBench's TD-MPC2; the commit says so). A
    # regression guard, not a learning check: it catches a change of loss, scale or
    # coefficient in TD-MPC2's update, which moves these means by far more than the tolerance.
    reference = json.loads((Path(__file__).parent / "data" / "tdmpc2_reference_metrics.json").read_text())
    assert reference["args"] == TRAIN_ARGS
    got = {(r["step"], r["seed"]): r for r in _records(trained)}
    for want in reference["records"]:
        have = got[(want["step"], want["seed"])]
        for key, value in want.items():
            if value is None or isinstance(value, str):
                assert have[key] == value, key
            else:
                np.testing.assert_allclose(have[key], value, rtol=REFERENCE_RTOL, atol=1e-6,
                                           err_msg=f"{key} at {want['step']}, seed {want['seed']}")


@SLOW
def test_chunk_is_compiled_once_across_calls(trained):
    # Two calls suffice: the first gets init's carry, every later one the chunk's own output
    # (a weak type, dtype or sharding that differs between the two would retrace the second).
    chunks = trained.steps // trained.trainer.schedule.steps_per_chunk
    assert chunks >= 2
    assert sum("chunk" in name for name in LOWERED_DURING_TRAINING) == 1, LOWERED_DURING_TRAINING


@SLOW
def test_the_chunk_traces_the_update_once(monkeypatch):
    # The metrics' shapes come from the same jitted update that the loop runs: a second trace
    # of the update cost a fifth of the chunk's tracing (benchmarks/chunk_trace.py).
    from gem_mjx import train

    runs = []
    one_update = train.SeedStep.one_update
    monkeypatch.setattr(train.SeedStep, "one_update", lambda self, *a, **k: runs.append(1) or one_update(self, *a, **k))
    cfg = config.validate(config.load(["algo=pompc_lr", "preset=tiny", "task=pendulum-swingup", "progress=false"]))
    trainer = train.make_train(cfg, train.make_env(cfg))
    jax.jit(trainer.chunk.__wrapped__).trace(trainer.carry_shapes())  # traced only: nothing compiles
    assert len(runs) == 1


@SLOW
def test_two_seeds_learn_different_parameters(trained):
    params = trained.carry.seeds.agent.params
    leaves = jax.tree.leaves(params)
    assert all(leaf.shape[0] == SEEDS for leaf in leaves)
    assert any(not np.allclose(np.asarray(leaf[0]), np.asarray(leaf[1])) for leaf in leaves)
    assert np.isfinite(np.concatenate([np.asarray(leaf).ravel() for leaf in leaves])).all()


@SLOW
def test_existing_run_dir_is_refused_before_any_work(trained):
    before = (trained.run_dir / "metrics.jsonl").read_bytes()
    cfg = config.load(TRAIN_ARGS + [f"run_dir={trained.run_dir}"])
    with pytest.raises(config.ConfigError, match="already exists"):
        run.train(cfg, echo=lambda *_: None)
    assert (trained.run_dir / "metrics.jsonl").read_bytes() == before


@SLOW
def test_sigint_stops_after_the_current_chunk_and_keeps_metrics(trained, tmp_path):
    cfg = config.load(TRAIN_ARGS + [f"run_dir={tmp_path / 'interrupted'}"])
    # Whatever handlers the process started with (a shell's background job starts with SIGINT
    # ignored, not with Python's default) must be back after the run.
    handlers_before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    result = run.train(cfg, echo=lambda *_: None,
                       on_chunk=lambda i: os.kill(os.getpid(), signal.SIGINT) if i == 0 else None)
    assert result.stopped and result.steps == 1000
    records = _records(result)
    assert [r["step"] for r in records] == [1000] * SEEDS  # the chunk (then a checkpoint, no extra evaluation)
    assert all(r.get("loss/value") is not None for r in records)
    assert (result.run_dir / "checkpoints" / "1000").is_dir()
    assert {s: signal.getsignal(s) for s in handlers_before} == handlers_before


def test_replay_that_cannot_fit_is_refused_with_its_size(tmp_path):
    # h1-stand: a replay of about 370 GiB per seed, refused on any machine; its reset traces in
    # a third of the time of preset=tiny's humanoid-walk (6 s against 18 s, 2-core CPU).
    cfg = config.load(["preset=tiny", "task=h1-stand", "capacity=1e9", f"run_dir={tmp_path / 'huge'}"])
    with pytest.raises(config.ConfigError, match=r"need about .* GiB per device .* lower replay.capacity"):
        run.train(cfg, echo=lambda *_: None)
    assert not (tmp_path / "huge").exists()


def test_seed_phase_is_ten_thousand_steps_on_humanoidbench():
    assert schedule.default_seed_steps(envs.make("h1hand-stand")) == 10_000
    assert schedule.default_seed_steps(envs.make("h1-walk")) == 10_000
    assert schedule.default_seed_steps(envs.make("cartpole-swingup")) == 2500  # max(1000, 5 * 500)


def test_memory_figures_use_the_unit_they_fill():
    assert [resources.format_bytes(n) for n in (3 * 2**30, 5.5 * 2**20, 2048, 12)] == ["3.00 GiB", "5.50 MiB", "2.00 KiB",
                                                                                "12 B"]


@SLOW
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


def test_a_job_too_short_for_one_episode_per_env_says_so():
    # cartpole-swingup's check: 64 envs x 315 steps of 1000-step episodes, no episode ended.
    note = run.short_episodes_note(20160, 64, 1000, can_terminate=False)
    assert "each of the 64 envs takes 315 of its 1000-step episode's steps" in note and "no training episode ends" in note
    assert "only where the task terminates" in run.short_episodes_note(20160, 64, 1000, can_terminate=True)
    assert run.short_episodes_note(20832, 16, 1000, can_terminate=False) is None  # 1302 steps per env
    assert run.short_episodes_note(16000, 16, 1000, can_terminate=False) is None  # exactly one episode
