"""Checkpoints and faults: a run stopped by a real SIGINT and resumed writes the same metrics
as one that ran through (bit for bit: the same compiled program on the same CPU); a second
SIGINT aborts without harming the last checkpoint; a crash mid-write leaves the previous
checkpoint usable; bad input and broken files get one-line errors and lose nothing."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from gem_mjx import cli, config
from gem_mjx.host import checkpoint, loop
from gem_mjx.host import run_dir as run_dir_lib

# Trains, compiles many programs or starts subprocesses: outside the fast loop (-m "not slow").
pytestmark = pytest.mark.slow

ARGS = ["algo=tdmpc2", "preset=tiny", "task=cartpole-balance", "num_envs=2", "seed_steps=100", "steps=1000",
        "seeds=2", "log_every=50", "eval_every=500", "eval_episodes=1", "episode_length=100", "capacity=1000",
        "checkpoint_every=200", "keep=2", "progress=false"]


def _train(*args, wait=True, **kwargs):
    # The suite's XLA flags (conftest.py), as in this process: the in-process runs below then
    # load the programs the first subprocess compiled (XLA flags are part of the cache key).
    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           # the suite's persistent compilation cache: every run after the first loads its programs
           "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir or "",
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.2", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
    proc = subprocess.Popen([sys.executable, "-m", "gem_mjx.cli", "train", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env, **kwargs)
    if wait:
        out, _ = proc.communicate(timeout=900)
        return proc.returncode, out
    return proc


def _records(run_dir: Path) -> list[dict]:
    out = []
    for line in (run_dir / "metrics.jsonl").read_text().splitlines():
        record = json.loads(line)
        for key in run_dir_lib.TIMING_KEYS:
            record.pop(key, None)
        out.append(record)
    return out


def _wait_for_records(run_dir: Path, count: int, proc, timeout=600):
    start = time.time()
    while time.time() - start < timeout:
        path = run_dir / "metrics.jsonl"
        if path.exists() and len(path.read_text().splitlines()) >= count:
            return
        assert proc.poll() is None, proc.communicate()[0][-3000:]
        time.sleep(0.05)
    raise AssertionError("the run logged nothing")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("ckpt")
    through = root / "through"
    code, out = _train(*ARGS, f"run_dir={through}")
    assert code == 0, out[-3000:]
    # Stopped by SIGINT after its third chunk was logged (2 seeds: 2 records per chunk)...
    stopped = root / "stopped"
    proc = _train(*ARGS, f"run_dir={stopped}", wait=False)
    _wait_for_records(stopped, 6, proc)
    proc.send_signal(signal.SIGINT)
    stop_out, _ = proc.communicate(timeout=600)
    stop_code = proc.returncode
    stop_records = _records(stopped)
    code, resume_out = _train(f"resume={stopped}")
    assert code == 0, resume_out[-3000:]
    return {"root": root, "through": through, "stopped": stopped, "stop_code": stop_code, "stop_out": stop_out,
            "stop_records": stop_records, "resume_out": resume_out}


def test_sigint_checkpoints_and_names_the_resume_command(runs):
    assert runs["stop_code"] == 0, runs["stop_out"][-2000:]
    assert f"gem-mjx train resume={runs['stopped']}" in runs["stop_out"]
    steps = sorted({r["step"] for r in runs["stop_records"]})
    assert steps[-1] < 1000  # it stopped early
    assert checkpoint.steps_on_disk(runs["stopped"])  # ... with a checkpoint of where it stopped


def test_resumed_run_equals_the_uninterrupted_one_bit_for_bit(runs):
    through, resumed = _records(runs["through"]), _records(runs["stopped"])
    assert [r["step"] for r in resumed] == [r["step"] for r in through]
    assert resumed == through  # every metric of every seed at every step, exactly
    assert "resuming from step" in runs["resume_out"]
    # keep=2: only the last two checkpoints stay
    assert checkpoint.steps_on_disk(runs["stopped"]) == [800, 1000]


def test_second_sigint_aborts_and_the_last_checkpoint_still_resumes(runs):
    run_dir = runs["root"] / "aborted"
    proc = _train(*ARGS, f"run_dir={run_dir}", wait=False)
    _wait_for_records(run_dir, 20, proc)  # past the checkpoint at step 200 (4 chunks)
    proc.send_signal(signal.SIGINT)
    lines = []
    for line in proc.stdout:  # the second Ctrl-C once the first is taken (signals coalesce)
        lines.append(line)
        if line.startswith("stop requested"):
            proc.send_signal(signal.SIGINT)
            break
    out = "".join(lines) + proc.communicate(timeout=600)[0]
    assert proc.returncode == 130, out[-2000:]
    assert "aborted" in out and f"resume={run_dir}" in out
    code, out = _train(f"resume={run_dir}")
    assert code == 0, out[-3000:]
    assert _records(run_dir) == _records(runs["through"])


def test_crash_between_write_and_rename_leaves_the_previous_checkpoint(runs, tmp_path):
    run_dir = tmp_path / "copy"
    shutil.copytree(runs["through"], run_dir)
    last = checkpoint.steps_on_disk(run_dir)[-1]
    # A write that never got renamed: Orbax's temporary directory of a later step.
    partial = checkpoint.checkpoint_dir(run_dir) / f"{last + 200}.orbax-checkpoint-tmp-1234"
    shutil.copytree(checkpoint.checkpoint_dir(run_dir) / str(last), partial)
    for f in sorted(partial.rglob("*"))[-3:]:
        if f.is_file():
            f.write_bytes(f.read_bytes()[: len(f.read_bytes()) // 2])
    assert checkpoint.steps_on_disk(run_dir)[-1] == last
    code, out = _train(f"resume={run_dir}", "steps=1200")
    assert code == 0, out[-3000:]
    assert f"resuming from step {last}" in out


def test_corrupt_checkpoint_names_the_file_and_offers_an_older_one(runs, tmp_path):
    run_dir = tmp_path / "corrupt"
    shutil.copytree(runs["through"], run_dir)
    older, last = checkpoint.steps_on_disk(run_dir)
    for f in (checkpoint.checkpoint_dir(run_dir) / str(last)).rglob("*"):
        if f.is_file() and f.stat().st_size > 100:
            f.write_bytes(b"\0" * 10)  # truncated
    code, out = _train(f"resume={run_dir}", "steps=1200")
    assert code == 2, out[-2000:]
    line = [l for l in out.splitlines() if l.startswith("gem-mjx: error:")]
    assert line and str(checkpoint.checkpoint_dir(run_dir) / str(last)) in line[0]
    assert f"resume_step={older}" in line[0]
    before = (run_dir / "metrics.jsonl").read_text()
    code, out = _train(f"resume={run_dir}", f"resume_step={older}", "steps=1200")
    assert code == 0, out[-3000:]
    assert (run_dir / f"metrics.jsonl.before-resume-{older}").read_text() == before  # nothing lost
    assert (run_dir / "checkpoints-abandoned" / str(last)).is_dir()


def test_resume_refuses_changed_config_unless_the_keys_are_safe(runs):
    code, out = _train(f"resume={runs['through']}", "lr=1e-2", "batch_size=4")
    assert code == 2 and "optim.lr" in out and "replay.batch_size" in out and "safe to change" in out, out[-2000:]
    code, out = _train(f"resume={runs['through']}", "steps=1100", "progress=false")
    assert code == 0, out[-3000:]
    assert max(r["step"] for r in _records(runs["through"])) == 1100


def test_existing_run_dir_is_refused_unless_resume_or_overwrite(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "metrics.jsonl").write_text("{}\n")
    with pytest.raises(config.ConfigError, match=r"already exists.*resume=.*overwrite=true"):
        loop.train(config.load(ARGS + ["steps=100", f"run_dir={run_dir}"]), echo=lambda *_: None)
    assert (run_dir / "metrics.jsonl").read_text() == "{}\n"


@pytest.mark.parametrize("args, message", [
    (["num_envs=0"], "env.num_envs must be a positive integer"),
    (["seeds=-2"], "train.seeds must be a positive integer"),
    (["batch_size=0"], "replay.batch_size must be a positive integer"),
    (["steps=0"], "train.steps must be a positive integer"),
    (["batch_size=5000"], "replay.batch_size (5000) must not exceed replay.capacity (1000)"),
    (["checkpoint_every=-1"], "checkpoint.checkpoint_every must be 0"),
    (["keep=0"], "checkpoint.keep must be a positive integer"),
])
def test_bad_numbers_are_one_line_errors(args, message, tmp_path, capsys):
    assert cli.main(["train", *ARGS, *args, f"run_dir={tmp_path / 'r'}"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not (tmp_path / "r").exists()


def test_unwritable_or_full_disk_is_refused_before_training(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(config.ConfigError, match="cannot create run dir"):
        loop.train(config.load(ARGS + [f"run_dir={blocker / 'run'}"]), echo=lambda *_: None)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(10**9, 10**9 - 1000, 1000))
    with pytest.raises(config.ConfigError, match=r"checkpoints need about .* free on"):
        loop.train(config.load(ARGS + [f"run_dir={tmp_path / 'full'}"]), echo=lambda *_: None)
    assert not (tmp_path / "full").exists()


def test_a_failing_checkpoint_write_stops_cleanly_and_keeps_the_previous(tmp_path, monkeypatch):
    real_save = checkpoint.Checkpoints.save
    calls = []

    def save(self, step, carry, host):
        calls.append(step)
        if len(calls) == 2:
            raise checkpoint.CheckpointError(f"writing checkpoint {step} failed: [Errno 28] No space left on device")
        return real_save(self, step, carry, host)

    monkeypatch.setattr(checkpoint.Checkpoints, "save", save)
    messages = []
    run_dir = tmp_path / "run"
    result = loop.train(config.load(ARGS + ["steps=600", f"run_dir={run_dir}"]), echo=messages.append)
    assert result.stopped and result.steps == 400
    assert checkpoint.steps_on_disk(run_dir) == [200]
    assert any("No space left on device" in m and "kept" in m for m in messages), messages
    # The speed estimate is taken once, on a chunk after the seed phase of 100 steps (whose
    # chunks run no updates and would overstate the speed).
    steady = [m for m in messages if m.startswith("steady state")]
    assert len(steady) == 1 and int(steady[0].split("steps ")[1].split("-")[0]) >= 100, steady
    assert not any(m.startswith("note: each of") for m in messages)  # 300 steps per env, episodes of 100


def test_nonfinite_env_is_reset_counted_and_kept_out_of_the_replay(tmp_path):
    import jax.numpy as jnp

    def poison(carry):  # env 1 of seed 0 gets a NaN velocity: its next physics step is NaN
        qvel = carry.seeds.env_state.data.qvel.at[0, 1].set(jnp.nan)
        data = carry.seeds.env_state.data.replace(qvel=qvel)
        return carry.replace(seeds=carry.seeds.replace(env_state=carry.seeds.env_state.replace(data=data)))

    cfg = config.load(ARGS + ["steps=100", f"run_dir={tmp_path / 'nan'}"])
    result = loop.train(cfg, echo=lambda *_: None, prepare_carry=poison)
    records = _records(result.run_dir)
    resets = {r["seed"]: sum(x.get("env/nonfinite_resets") or 0 for x in records if x["seed"] == r["seed"])
              for r in records}
    assert resets == {0: 1, 1: 0}
    replay = result.carry.seeds.replay
    assert np.isfinite(np.asarray(replay.obs)).all() and np.isfinite(np.asarray(replay.reward)).all()
    assert np.isfinite(np.asarray(result.carry.seeds.env_state.obs)).all()


def test_first_chunk_compile_time_and_peak_memory_are_logged(runs):
    records = [json.loads(line) for line in (runs["through"] / "metrics.jsonl").read_text().splitlines()]
    records = [r for r in records if r["step"] <= 1000]  # the first process's (a test resumes the run to 1100)
    assert records[0]["compile_s"] > 0 and records[0]["peak_memory_bytes"] > 10**6
    # The evaluation program compiled in the background: its time and the first evaluation's wait
    # for it are logged once per seed, at the first evaluation.
    evaluated = [r for r in records if "eval/return" in r]
    logged = [r for r in records if "eval_compile_s" in r]
    assert logged == [r for r in evaluated if r["step"] == evaluated[0]["step"]] and len(logged) == 2
    assert all(r["eval_compile_s"] > 0 and 0 <= r["eval_compile_wait_s"] <= r["eval_compile_s"] for r in logged)


def test_record_plays_the_latest_checkpoint_of_each_seed(runs, tmp_path):
    pytest.importorskip("rerun")
    import jax

    from gem_mjx import train
    from viz import record

    run_dir = tmp_path / "rec"
    shutil.copytree(runs["through"], run_dir)
    last = checkpoint.steps_on_disk(run_dir)[-1]
    messages = []
    path = record.record_run(run_dir, episodes=1, seed=1, echo=messages.append)
    assert any(f"seed 1: checkpoint step {last}" in m for m in messages), messages
    assert path.stat().st_size > 1000
    cfg = config.load_file(run_dir / "config.yaml")
    params = {}
    for seed in (0, 1):
        one = config.apply_mapping(cfg, {"train": {"seeds": 1, "seed": seed, "devices": 1}})
        trainer = train.make_train(one, train.make_env(one))
        carry, label = record._agent(trainer, run_dir, seed)
        assert label == f"checkpoint step {last}"
        params[seed] = carry.seeds.agent.params
        fresh = trainer.init(seed).seeds.agent.params
        assert not all(np.allclose(a, b) for a, b in zip(jax.tree.leaves(params[seed]), jax.tree.leaves(fresh)))
    # each seed's own trained networks, not one seed's twice
    assert not all(np.allclose(a, b) for a, b in zip(jax.tree.leaves(params[0]), jax.tree.leaves(params[1])))


def test_interrupt_before_training_says_nothing_was_trained(tmp_path):
    def interrupt(carry):  # Ctrl-C while the job is still being set up
        raise KeyboardInterrupt

    messages = []
    run_dir = tmp_path / "early"
    with pytest.raises(KeyboardInterrupt):
        loop.train(config.load(ARGS + ["steps=100", f"run_dir={run_dir}"]), echo=messages.append,
                   prepare_carry=interrupt)
    assert any(m.startswith("interrupted before training began") and str(run_dir) in m for m in messages), messages
    assert not (run_dir / "metrics.jsonl").exists() and (run_dir / "config.yaml").exists()


def test_a_healthy_run_records_its_value_range_and_nothing_outside(runs):
    from gem_mjx.host import value_range

    summary = json.loads((runs["through"] / "summary.json").read_text())
    allowed = value_range.for_config(config.load_file(runs["through"] / "config.yaml"))
    assert summary["value_range"] == pytest.approx([allowed.low, allowed.high]) and allowed.high > 0
    assert summary["out_of_range"] == []


def test_values_outside_the_range_are_warned_once_listed_and_kept_across_a_resume(tmp_path, monkeypatch):
    from gem_mjx.host import value_range

    # A range the learned Qs must leave: rewards of at most 1e-5 per step.
    tight = lambda reward_range, discount, soft: value_range.value_range((0.0, 1e-5), discount, soft)  # noqa: E731
    monkeypatch.setattr(loop, "value_range", tight)
    run_dir, messages = tmp_path / "run", []
    result = loop.train(config.load(ARGS + ["steps=300", f"run_dir={run_dir}"]), echo=messages.append)
    assert not result.stopped and result.steps == 300  # a warning, not a stop
    warnings = [m for m in messages if m.startswith("warning: seed ")]
    listed = json.loads((run_dir / "summary.json").read_text())["out_of_range"]
    assert listed == result.out_of_range and len(warnings) == len(listed) > 0
    assert {e["metric"] for e in listed} >= {"value/q", "value/td_target"} and {e["seed"] for e in listed} == {0, 1}
    assert all(100 <= e["first_step"] <= 300 and e["worst_value"] >= e["first_value"] > 0 for e in listed)
    assert "value estimates outside" in messages[-1]
    # The checkpoint keeps the list: the resumed job warns only of new (seed, metric) pairs.
    legacy = tmp_path / "legacy"
    shutil.copytree(run_dir, legacy)
    resumed_messages = []
    cfg = run_dir_lib.resume_config(run_dir, ["steps=400"])
    resumed = loop.train(cfg, echo=resumed_messages.append, resume=run_dir)
    before = {(e["seed"], e["metric"]): e for e in listed}
    after = {(e["seed"], e["metric"]): e for e in resumed.out_of_range}
    assert after.keys() >= before.keys()
    assert all(after[k]["first_step"] == before[k]["first_step"] for k in before)
    new = [m for m in resumed_messages if m.startswith("warning: seed ")]
    assert len(new) == len(after) - len(before)
    # A checkpoint from before the check has no list: the resumed job finds it in the log it keeps.
    real_restore = checkpoint.Checkpoints.restore

    def restore_without_list(self, step, fresh_replay):
        carry, host = real_restore(self, step, fresh_replay=fresh_replay)
        host.pop("out_of_range")
        return carry, host

    monkeypatch.setattr(checkpoint.Checkpoints, "restore", restore_without_list)
    from_legacy = loop.train(run_dir_lib.resume_config(legacy, ["steps=400"]), echo=lambda *_: None, resume=legacy)
    again = {(e["seed"], e["metric"]): e for e in from_legacy.out_of_range}
    assert again.keys() >= before.keys() and all(again[k]["first_step"] == before[k]["first_step"] for k in before)
