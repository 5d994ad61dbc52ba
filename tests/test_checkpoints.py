"""Checkpoints and faults: a run stopped by a real SIGINT and resumed writes the same metrics
as one that ran through (bit for bit: the same compiled program on the same CPU); a second
SIGINT aborts without harming the last checkpoint; a crash mid-write leaves the previous
checkpoint usable; a checkpoint damaged on disk (a flipped byte in any item, a truncated or
missing file) fails its digest and the resume falls back to the previous one exactly; a job
whose every seed froze stops with its own exit status; bad input and broken files get
one-line errors and lose nothing."""

import contextlib
import io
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
from gem_mjx.host import checkpoint, loop, trainers
from gem_mjx.host import run_dir as run_dir_lib

# Trains, compiles many programs or starts subprocesses: outside the fast loop (-m "not slow").
pytestmark = pytest.mark.slow

from helpers.tiny_job import ARGS
from helpers.tiny_job import records as _records


def _train(*args, wait=True, script=None, **kwargs):
    # The suite's XLA flags (conftest.py), as in this process: the in-process runs below then
    # load the programs the first subprocess compiled (XLA flags are part of the cache key).
    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           # the suite's persistent compilation cache: every run after the first loads its programs
           "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir or "",
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.2", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
    command = ["-m", "gem_mjx.cli", "train"] if script is None else [str(script)]  # a script runs `gem-mjx train`
    proc = subprocess.Popen([sys.executable, *command, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env, **kwargs)
    if wait:
        out, _ = proc.communicate(timeout=900)
        return proc.returncode, out
    return proc


def _train_here(*args) -> tuple[int, str]:
    """``gem-mjx train ARGS`` in this process, where no signal is sent: its exit status and
    output. A job whose programs an earlier one of this process built reuses them
    (gem_mjx/host/trainers.py) instead of starting a process that traces them again."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        code = cli.main(["train", *args])
    return code, out.getvalue()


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
    trainers.clear()  # its first chunk compiles (or loads from the cache): compile_s is logged below
    code, out = _train_here(*ARGS, f"run_dir={through}")
    assert code == 0, out[-3000:]
    pristine = root / "pristine"  # `through` as it ran: a test below resumes `through` itself
    shutil.copytree(through, pristine)
    # Stopped by SIGINT after its third chunk was logged (2 seeds: 2 records per chunk)...
    stopped = root / "stopped"
    proc = _train(*ARGS, f"run_dir={stopped}", wait=False)
    _wait_for_records(stopped, 6, proc)
    proc.send_signal(signal.SIGINT)
    stop_out, _ = proc.communicate(timeout=600)
    stop_code = proc.returncode
    stop_records = _records(stopped)
    code, resume_out = _train_here(f"resume={stopped}")
    assert code == 0, resume_out[-3000:]
    return {"root": root, "through": through, "pristine": pristine, "stopped": stopped, "stop_code": stop_code, "stop_out": stop_out,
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
    # The helper holds the stop's checkpoint open until the second SIGINT (its docstring: why).
    from helpers.stop_then_abort import WAITING

    run_dir = runs["root"] / "aborted"
    helper = Path(__file__).parent / "helpers" / "stop_then_abort.py"
    proc = _train(*ARGS, f"run_dir={run_dir}", wait=False, script=helper)
    _wait_for_records(run_dir, 20, proc)  # past the checkpoint at step 200 (4 chunks)
    proc.send_signal(signal.SIGINT)
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if line.startswith(WAITING):
            proc.send_signal(signal.SIGINT)
            break
    out = "".join(lines) + proc.communicate(timeout=600)[0]
    assert proc.returncode == 130, out[-2000:]
    assert "stop requested" in out and "aborted" in out and f"resume={run_dir}" in out
    code, out = _train_here(f"resume={run_dir}")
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
    code, out = _train_here(f"resume={run_dir}", "steps=1200")
    assert code == 0, out[-3000:]
    assert f"resuming from step {last}" in out


def _largest(step_dir: Path, item: str) -> Path:
    return max((f for f in (step_dir / item).rglob("*") if f.is_file()), key=lambda f: f.stat().st_size)


def _flip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x40
    path.write_bytes(bytes(data))


def _damage(step_dir: Path, how: str) -> str:
    """Damage a checkpoint on disk as bit rot, a bad disk or a cut copy would; the file's name."""
    item = {"flip-state": "state", "flip-replay": "replay", "flip-host": "host", "truncate": "state",
            "missing": "replay", "no-digest-truncated": "replay"}[how]
    target = _largest(step_dir, item)
    if how.startswith("flip"):
        _flip(target)
    elif how == "missing":
        target.unlink()
    else:
        target.write_bytes(target.read_bytes()[: target.stat().st_size // 2])
        if how == "no-digest-truncated":  # a checkpoint from before its digest: Orbax's read fails instead
            (step_dir / checkpoint.DIGEST).unlink()
    return str(target.relative_to(step_dir))


@pytest.fixture(scope="module")
def restored_800(runs, tmp_path_factory):
    """The carry an intact checkpoint 800 of the uninterrupted run restores to (no training: steps=800)."""
    run_dir = tmp_path_factory.mktemp("intact") / "run"
    shutil.copytree(runs["pristine"], run_dir)
    result = loop.train(run_dir_lib.resume_config(run_dir, ["steps=800"]), echo=lambda *_: None, resume=run_dir,
                        resume_step=800)
    assert result.resumed_from == 800 and result.skipped == []
    return jax.device_get(result.carry)


@pytest.mark.parametrize("how", ["flip-state", "flip-replay", "flip-host", "truncate", "missing",
                                 "no-digest-truncated"])
def test_a_damaged_checkpoint_is_set_aside_and_the_previous_restores_exactly(how, runs, restored_800, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(runs["pristine"], run_dir)
    root = checkpoint.checkpoint_dir(run_dir)
    assert checkpoint.steps_on_disk(run_dir) == [800, 1000] and checkpoint.verify(root / "1000") is None
    name = _damage(root / "1000", how)
    if how != "no-digest-truncated":
        assert name in checkpoint.verify(root / "1000")
    messages = []
    result = loop.train(run_dir_lib.resume_config(run_dir, ["steps=800"]), echo=messages.append, resume=run_dir)
    assert result.resumed_from == 800 and [s for s, _ in result.skipped] == [1000]
    why = result.skipped[0][1]
    assert (name in why) if how != "no-digest-truncated" else ("unreadable" in why), why
    aside = run_dir / "checkpoints-damaged" / "1000"
    assert aside.is_dir() and checkpoint.steps_on_disk(run_dir) == [800]  # renamed, not deleted
    assert any(f"checkpoint {root / '1000'} is damaged" in m and str(aside) in m for m in messages), messages
    assert any(m.startswith("resuming from step 800") and "skipped checkpoint 1000" in m for m in messages)
    # The run's metrics up to the checkpoint it resumed from are the uninterrupted run's, as written.
    kept = (run_dir / "metrics.jsonl").read_text().splitlines()
    original = (runs["pristine"] / "metrics.jsonl").read_text().splitlines()
    assert kept == [line for line in original if json.loads(line)["step"] <= 800]
    # ... and the carry is checkpoint 800's, bit for bit.
    got, want = jax.tree.leaves(jax.device_get(result.carry)), jax.tree.leaves(restored_800)
    assert len(got) == len(want) and all(np.array_equal(a, b) for a, b in zip(got, want))


def test_without_an_intact_checkpoint_the_resume_is_one_error_naming_each(runs, tmp_path, capsys):
    run_dir = tmp_path / "run"
    shutil.copytree(runs["pristine"], run_dir)
    root = checkpoint.checkpoint_dir(run_dir)
    _damage(root / "1000", "flip-replay")
    _damage(root / "800", "missing")
    before = (run_dir / "metrics.jsonl").read_text()
    assert cli.main(["train", f"resume={run_dir}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"gem-mjx: error: resume={run_dir.absolute()}: no intact checkpoint")
    assert "tried 1000 (" in err and "; 800 (" in err and str(run_dir.absolute() / "checkpoints-damaged") in err
    assert sorted(p.name for p in (run_dir / "checkpoints-damaged").iterdir()) == ["1000", "800"]
    assert (run_dir / "metrics.jsonl").read_text() == before  # nothing lost


def test_resume_says_what_it_skipped_and_equals_the_uninterrupted_run_bit_for_bit(runs, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(runs["pristine"], run_dir)
    name = _damage(checkpoint.checkpoint_dir(run_dir) / "1000", "flip-replay")
    code, out = _train_here(f"resume={run_dir}")
    assert code == 0, out[-3000:]
    resumed = [line for line in out.splitlines() if line.startswith("resuming from step 800")]
    assert resumed and f"skipped checkpoint 1000: it failed its digest check: {name}" in resumed[0], out[-2000:]
    assert _records(run_dir) == _records(runs["pristine"])  # from step 800 on, every metric exactly
    assert checkpoint.steps_on_disk(run_dir) == [800, 1000]
    assert checkpoint.verify(checkpoint.checkpoint_dir(run_dir) / "1000") is None  # the new one has its digest


def test_every_seed_frozen_at_its_restore_step_stops_with_exit_3_as_a_damaged_checkpoint(runs, tmp_path, monkeypatch):
    # Every restored seed's parameters NaN: damage that no digest can see, as a state saved already diverged.
    real_restore = checkpoint.Checkpoints.restore

    def restore_poisoned(self, step, fresh_replay=None, echo=print):
        carry, host = real_restore(self, step, fresh_replay, echo)
        agent = carry.seeds.agent
        params = jax.tree.map(lambda x: x * np.nan if np.issubdtype(x.dtype, np.floating) else x, agent.params)
        return carry.replace(seeds=carry.seeds.replace(agent=agent.replace(params=params))), host

    monkeypatch.setattr(checkpoint.Checkpoints, "restore", restore_poisoned)
    run_dir = tmp_path / "run"
    shutil.copytree(runs["pristine"], run_dir)
    code, out = _train_here(f"resume={run_dir}", "steps=1200")
    assert code == cli.EXIT_ALL_FROZEN == 3, out[-3000:]
    froze = [line for line in out.splitlines() if line.startswith("seed ")]
    assert len(froze) == 2 and all("froze at step 1000, the step its checkpoint" in line
                                   and "damaged or already diverged" in line for line in froze), out[-2000:]
    stop = [line for line in out.splitlines() if line.startswith(f"stopping {run_dir} at step 1050")]
    assert stop and "every seed is frozen" in stop[0] and "damaged or diverged checkpoint" in stop[0], out[-2000:]
    assert not any(line.startswith("done:") for line in out.splitlines())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["all_frozen"] and summary["stopped"] and summary["steps"] == 1050
    assert "every seed is frozen" in summary["stop_cause"]
    assert all(s["frozen"] and s["frozen_at_restore"] and s["frozen_step"] == 1000 for s in summary["seeds"])
    assert checkpoint.steps_on_disk(run_dir) == [800, 1000]  # no checkpoint of the dead state pushed one out


def test_resume_refuses_changed_config_unless_the_keys_are_safe(runs):
    code, out = _train_here(f"resume={runs['through']}", "lr=1e-2", "batch_size=4")
    assert code == 2 and "optim.lr" in out and "replay.batch_size" in out and "safe to change" in out, out[-2000:]
    code, out = _train_here(f"resume={runs['through']}", "steps=1100", "progress=false")
    assert code == 0, out[-3000:]
    assert max(r["step"] for r in _records(runs["through"])) == 1100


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
    from gem_mjx.host import recording

    run_dir = tmp_path / "rec"
    shutil.copytree(runs["through"], run_dir)
    last = checkpoint.steps_on_disk(run_dir)[-1]
    messages = []
    path = recording.record_run(run_dir, episodes=1, seed=1, echo=messages.append)
    assert any(f"seed 1: checkpoint step {last}" in m for m in messages), messages
    assert path.stat().st_size > 1000
    cfg = config.load_file(run_dir / "config.yaml")
    params = {}
    for seed in (0, 1):
        one = config.apply_mapping(cfg, {"train": {"seeds": 1, "seed": seed, "devices": 1}})
        trainer = train.make_train(one, train.make_env(one))
        carry, label = recording.load_agent(trainer, run_dir, seed)
        assert label == f"checkpoint step {last}"
        params[seed] = carry.seeds.agent.params
        fresh = trainer.init(seed).seeds.agent.params
        assert not all(np.allclose(a, b) for a, b in zip(jax.tree.leaves(params[seed]), jax.tree.leaves(fresh)))
    # each seed's own trained networks, not one seed's twice
    assert not all(np.allclose(a, b) for a, b in zip(jax.tree.leaves(params[0]), jax.tree.leaves(params[1])))


def test_a_healthy_run_records_its_value_range_and_nothing_outside(runs):
    from gem_mjx.host import value_range

    summary = json.loads((runs["through"] / "summary.json").read_text())
    allowed = value_range.for_config(config.load_file(runs["through"] / "config.yaml"))
    assert summary["value_range"] == pytest.approx([allowed.low, allowed.high]) and allowed.high > 0
    assert summary["out_of_range"] == []

