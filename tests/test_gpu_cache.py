"""benchmarks/gpu.sh cache-save / cache-restore / cache-build: the compilation cache packed into
pieces and unpacked byte for byte where it came from (once), a restore elsewhere warned of, a
JAX program compiled before the packing loaded from the restored cache in a fresh process, and
a training run stopped once compiled with its programs packed."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _gpu_sh(*args, timeout=120, **env):
    # From a folder without .whl/ (a checkout may hold the GPU machine's wheels there): gem_mjx is
    # importable from the installed package.
    cwd = Path(env["OUT"]).parent / "cwd"
    cwd.mkdir(parents=True, exist_ok=True)
    return subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu.sh"), *args], cwd=cwd, capture_output=True,
                          text=True, env={**os.environ, **env}, timeout=timeout)


def test_the_cache_round_trips_in_pieces_and_is_restored_once(tmp_path):
    cache, out = tmp_path / "cache", tmp_path / "out"
    (cache / "sub").mkdir(parents=True)
    rng = np.random.default_rng(0)
    files = {"jit_chunk-abc-cache": rng.bytes(16_000_000), "jit_init-def-cache": rng.bytes(1000),
             "sub/x-atime": b"1"}
    for name, data in files.items():
        (cache / name).write_bytes(data)
    saved = _gpu_sh("cache-save", OUT=str(out), GEM_MJX_JAX_CACHE=str(cache))
    assert saved.returncode == 0, saved.stderr
    pieces = sorted(out.glob("jax_cache.tgz.part-*"))
    assert [p.name for p in pieces] == ["jax_cache.tgz.part-00", "jax_cache.tgz.part-01"]
    assert all(p.stat().st_size <= 15_000_000 for p in pieces)
    for target, warned in ((cache, False), (tmp_path / "elsewhere", True)):
        if target == cache:
            subprocess.run(["rm", "-rf", str(cache)], check=True)
        restored = _gpu_sh("cache-restore", OUT=str(tmp_path / "o"), JAX_CACHE_IN=str(out), GEM_MJX_JAX_CACHE=str(target))
        assert restored.returncode == 0, restored.stderr
        assert f"restored 3 compilation cache files from {out} into {target}" in restored.stdout
        assert all((target / name).read_bytes() == data for name, data in files.items())
        assert ("their programs will compile again here" in restored.stderr) == warned, restored.stderr
        assert (f"GEM_MJX_JAX_CACHE={cache}" in restored.stderr) == warned
        again = _gpu_sh("cache-restore", OUT=str(tmp_path / "o"), JAX_CACHE_IN=str(out), GEM_MJX_JAX_CACHE=str(target))
        assert again.returncode == 0 and again.stdout == ""  # once per cache
    missing = _gpu_sh("cache-save", OUT=str(out), GEM_MJX_JAX_CACHE=str(tmp_path / "none"))
    assert missing.returncode == 2 and f"no compilation cache at {tmp_path / 'none'}" in missing.stderr


COMPILE = """
import logging, sys, jax, jax.numpy as jnp
logging.basicConfig(level=logging.DEBUG, stream=sys.stdout)
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
def product(x):
    return jnp.sin(x) @ jnp.cos(x).T
print(float(jax.jit(product)(jnp.ones((64, 64))).sum()))
"""


def _compile(cache: Path) -> str:
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    done = subprocess.run([sys.executable, "-c", COMPILE, str(cache)], capture_output=True, text=True, env=env,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout + done.stderr


def test_a_program_compiled_before_packing_loads_from_the_restored_cache(tmp_path):
    cache, out = tmp_path / "cache", tmp_path / "out"
    assert "cache hit for 'jit_product'" not in _compile(cache).lower()
    assert _gpu_sh("cache-save", OUT=str(out), GEM_MJX_JAX_CACHE=str(cache)).returncode == 0
    subprocess.run(["rm", "-rf", str(cache)], check=True)
    assert _gpu_sh("cache-restore", OUT=str(tmp_path / "o"), JAX_CACHE_IN=str(out),
                   GEM_MJX_JAX_CACHE=str(cache)).returncode == 0
    assert "persistent compilation cache hit for 'jit_product'" in _compile(cache).lower()


@pytest.mark.slow  # compiles a tiny training job
def test_cache_build_stops_a_run_once_compiled_and_packs_its_programs(tmp_path):
    import shutil
    import tarfile

    cache, out = tmp_path / "cache", tmp_path / "out"
    (cache).mkdir()
    (cache / "jit_old-cache").write_bytes(b"an earlier job's")  # CACHE_CLEAR=1 drops it...
    carried = tmp_path / "carried"
    carried.mkdir()
    (carried / "jit_carried-cache").write_bytes(b"a carried job's")
    assert _gpu_sh("cache-save", OUT=str(tmp_path / "cwd" / ".jax_cache"), GEM_MJX_JAX_CACHE=str(carried)).returncode == 0
    name = f"cache-build-test-{os.getpid()}"  # gpu.sh's run dirs are under /tmp/gem_runs
    spec = (f"{name}=algo=tdmpc2 preset=tiny task=cartpole-balance num_envs=2 seed_steps=100 steps=5000"
            " log_every=100 eval_every=2500 eval_episodes=1 capacity=1000 checkpoint_every=0 save_replay=false")
    try:
        done = _gpu_sh("cache-build", spec, timeout=900, OUT=str(out), GEM_MJX_JAX_CACHE=str(cache), CACHE_CLEAR="1")
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
        assert f"{name} compiled" in done.stdout
        summary = json.loads((Path("/tmp/gem_runs") / name / "summary.json").read_text())
        assert summary["stopped"] and summary["steps"] < 5000  # stopped early, cleanly
    finally:
        shutil.rmtree(Path("/tmp/gem_runs") / name, ignore_errors=True)
        Path(f"/tmp/gem_runs/{name}.log").unlink(missing_ok=True)
    packed = out / "packed.tgz"
    packed.write_bytes(b"".join(p.read_bytes() for p in sorted(out.glob("jax_cache.tgz.part-*"))))
    with tarfile.open(packed) as tar:
        names = [Path(n).name for n in tar.getnames()]
    assert any(n.startswith("jit_chunk-") for n in names) and any(n.startswith("jit_evaluate-") for n in names)
    assert "jit_old-cache" not in names and ".saved_from" in names
    assert "jit_carried-cache" not in names  # ...and unpacks nothing carried into the cleared cache


def test_cache_build_refuses_a_bad_or_used_run_name_before_starting_anything(tmp_path):
    out = tmp_path / "out"
    bad = _gpu_sh("cache-build", "a.b=algo=tdmpc2", OUT=str(out), GEM_MJX_JAX_CACHE=str(tmp_path / "c"))
    assert bad.returncode == 2 and "run name 'a.b': use letters, digits, '_' and '-'" in bad.stderr
    used = Path("/tmp/gem_runs") / f"cache-build-used-{os.getpid()}"
    used.mkdir(parents=True)
    try:
        again = _gpu_sh("cache-build", f"{used.name}=algo=tdmpc2", OUT=str(out), GEM_MJX_JAX_CACHE=str(tmp_path / "c"))
        assert again.returncode == 2 and f"{used} exists: name the run anew" in again.stderr
        assert not (tmp_path / "c").exists() and not list(out.glob("jax_cache*"))
    finally:
        used.rmdir()


def test_a_shorter_save_leaves_no_stale_pieces(tmp_path):
    cache, out = tmp_path / "cache", tmp_path / "out"
    cache.mkdir()
    (cache / "big-cache").write_bytes(np.random.default_rng(1).bytes(20_000_000))
    assert _gpu_sh("cache-save", OUT=str(out), GEM_MJX_JAX_CACHE=str(cache)).returncode == 0
    assert len(list(out.glob("jax_cache.tgz.part-*"))) == 2
    (cache / "big-cache").unlink()
    (cache / "small-cache").write_bytes(b"x")
    assert _gpu_sh("cache-save", OUT=str(out), GEM_MJX_JAX_CACHE=str(cache)).returncode == 0
    assert [p.name for p in out.glob("jax_cache.tgz.part-*")] == ["jax_cache.tgz.part-00"]


@pytest.mark.slow  # compiles a tiny training job
def test_learn_stop_waits_for_the_evaluation_then_stops_only_the_training_runs(tmp_path):
    import shutil
    import time

    out = tmp_path / "out"
    name = f"learn-stop-test-{os.getpid()}"  # gpu.sh's run dirs are under /tmp/gem_runs
    # The programs of the checkpoint tests' job (tests/helpers/tiny_job.py: the fields that the
    # compiled programs read are the same), from the suite's cache where that job has run.
    spec = (f"{name}=algo=tdmpc2 preset=tiny task=cartpole-balance num_envs=2 seed_steps=100 steps=100000 seeds=2"
            " log_every=50 eval_every=400 eval_episodes=1 episode_length=100 capacity=1000 checkpoint_every=0"
            " save_replay=false")
    # A process whose command line names the run's training command (as a shell calling gpu.sh
    # may): the stop must leave it alone. Python, so that a stray SIGINT would end it at once.
    bystander = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)",
                                  f"python3 -m gem_mjx.cli train run_dir=/tmp/gem_runs/{name} "])
    try:
        started = _gpu_sh("learn-start", spec, OUT=str(out), GEM_MJX_JAX_CACHE=jax.config.jax_compilation_cache_dir)
        assert started.returncode == 0, started.stderr
        begun = time.monotonic()
        # STOP_RUNS: this run alone (another test's run may be training beside it).
        stopped = _gpu_sh("learn-stop", "400", "600", timeout=900, OUT=str(out), STOP_RUNS=name)
        assert stopped.returncode == 0, stopped.stdout[-2000:] + stopped.stderr[-2000:]
        assert f"sent SIGINT to {name}" in stopped.stdout
        training = f"^[^ ]*python[0-9.]* -m gem_mjx.cli train .*run_dir=/tmp/gem_runs/{name} "
        assert subprocess.run(["pgrep", "-f", training]).returncode == 1  # it exited
        summary = json.loads((out / f"{name}_summary.json").read_text())
        assert summary["stopped"] and 400 <= summary["steps"] < 100000, summary  # after its evaluation
        evals = [json.loads(line) for line in (out / f"{name}_metrics.jsonl").read_text().splitlines()]
        assert any(r.get("eval/return") is not None and r["step"] >= 400 for r in evals)
        assert time.monotonic() - begun < 600  # it stopped once evaluated, not at its limit
        assert bystander.poll() is None  # still running
        bad = _gpu_sh("learn-stop", "soon", OUT=str(out), STOP_RUNS=name)
        assert bad.returncode == 2 and "STEP must be a number of env steps, got 'soon'" in bad.stderr
    finally:
        bystander.kill()
        subprocess.run(["pkill", "-INT", "-f", f"^[^ ]*python[0-9.]* -m gem_mjx.cli train .*run_dir=/tmp/gem_runs/{name} "])
        shutil.rmtree(Path("/tmp/gem_runs") / name, ignore_errors=True)
        Path(f"/tmp/gem_runs/{name}.log").unlink(missing_ok=True)
