import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import envs
from gem_mjx import cli
from gem_mjx.host import bench


def run_cli(capsys, *argv):
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_tasks_lists_every_registered_task(capsys):
    code, out, _ = run_cli(capsys, "tasks")
    assert code == 0
    listed = [line.split()[0] for line in out.splitlines()]
    assert listed == envs.names()


def test_algos_lists_each_variant_with_its_description(capsys):
    code, out, _ = run_cli(capsys, "algos")
    assert code == 0
    lines = {line.split()[0]: line for line in out.splitlines()}
    assert sorted(lines) == ["bmpc", "gem", "gem_no_gpd", "gem_only_pi_bc", "gem_only_pi_s", "pompc", "pompc_lr",
                             "tdmpc2"]
    assert "max-entropy policy" in lines["tdmpc2"] and "two decentralized MPPI branches" in lines["gem"]


def test_unknown_task_fails_with_one_line_listing_valid_tasks(capsys):
    for argv in (("train", "task=nope"), ("config", "task=nope"), ("bench", "env", "task=nope")):
        code, out, err = run_cli(capsys, *argv)
        assert code == 2
        lines = err.strip().splitlines()
        assert len(lines) == 1
        assert "unknown task 'nope'" in lines[0]
        for name in envs.names():
            assert name in lines[0]


def test_train_refuses_bad_keys_before_any_work(capsys, tmp_path):
    code, _, err = run_cli(capsys, "train", "colour=red", f"run_dir={tmp_path / 'run'}")
    assert code == 2 and "unknown config key 'colour'" in err
    assert not (tmp_path / "run").exists()


def test_train_says_which_algos_exist(capsys, tmp_path):
    code, _, err = run_cli(capsys, "train", "algo=gemm", "preset=cpu", f"run_dir={tmp_path / 'run'}")
    assert code == 2 and "unknown algo 'gemm'" in err and "gem, gem_no_gpd" in err and "tdmpc2" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "run").exists()


def test_config_prints_a_loadable_resolved_config(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "config", "preset=cpu", "task=cartpole-swingup")
    assert code == 0
    data = yaml.safe_load(out)
    assert data["env"]["task"] == "cartpole-swingup" and data["preset"] == "cpu"
    path = tmp_path / "c.yaml"
    path.write_text(out)
    code, out2, _ = run_cli(capsys, "config", f"config={path}")
    assert code == 0 and out2 == out


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for command in ("tasks", "algos", "config", "train", "bench"):
        assert command in out
    with pytest.raises(SystemExit):
        cli.main(["bench", "--help"])
    assert "num_envs" in capsys.readouterr().out


def test_bench_rejects_unknown_override(capsys):
    code, _, err = run_cli(capsys, "bench", "env", "task=pendulum-swingup", "colour=red")
    assert code == 2 and "unknown override 'colour' for task 'pendulum-swingup'; valid overrides:" in err


@pytest.mark.slow  # compiles a full rollout or a train chunk
def test_bench_env_measures_a_real_rollout(capsys):
    result = bench.bench_env("pendulum-swingup", num_envs=2, steps=5, repeats=2)
    assert result.finite and result.compile_s > 0 and result.step_ms > 0
    assert result.physics_steps_per_s == pytest.approx(2 * result.env_steps_per_s)
    code, out, _ = run_cli(capsys, "bench", "env", "task=pendulum-swingup", "num_envs=2", "steps=5", "repeats=1",
                           "autoreset=false")
    assert code == 0 and "| pendulum-swingup | 2 | off |" in out
    code, out, _ = run_cli(capsys, "bench", "env", "task=pendulum-swingup", "num_envs=2", "steps=5", "repeats=1")
    assert code == 0 and "env steps/s" in out and "| pendulum-swingup | 2 | on |" in out


def test_console_script_runs_with_clean_output():
    script = shutil.which("gem-mjx", path=str(Path(sys.executable).parent)) or shutil.which("gem-mjx")
    assert script, "the gem-mjx console script is not installed (pip install -e '.[test]')"
    proc = subprocess.run([script, "tasks"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.split()[0] == envs.names()[0]
    assert "warp" not in proc.stdout.lower()
    proc = subprocess.run([script, "train", "task=nope"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1


@pytest.mark.slow  # compiles a full rollout or a train chunk
def test_bench_train_reports_steady_state_rates(capsys):
    code, out, err = run_cli(capsys, "bench", "train", "algo=tdmpc2", "preset=tiny", "task=pendulum-swingup",
                             "num_envs=2", "log_every=16", "chunks=1")
    assert code == 0, err
    assert "h per 1M steps" in out and "| tdmpc2 | pendulum-swingup | tiny | 2 | 1 |" in out


def test_bench_train_rejects_bad_input(capsys):
    code, _, err = run_cli(capsys, "bench", "train", "chunks=0", "preset=tiny")
    assert code == 2 and "chunks must be a positive integer" in err
    code, _, err = run_cli(capsys, "bench", "train", "algo=nope")
    assert code == 2 and "unknown algo 'nope'; valid algos: bmpc, gem" in err


def test_compilation_cache_dir_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cli.compilation_cache_dir({}) == str(tmp_path / ".cache" / "gem-mjx" / "jax")
    assert cli.compilation_cache_dir({"GEM_MJX_JAX_CACHE": "/data/jc"}) == "/data/jc"
    for off in ("off", "", "0", "none"):
        assert cli.compilation_cache_dir({"GEM_MJX_JAX_CACHE": off}) is None
    # JAX's own variable: JAX applies it, the CLI leaves it alone.
    assert cli.compilation_cache_dir({"JAX_COMPILATION_CACHE_DIR": "/x", "GEM_MJX_JAX_CACHE": "/y"}) is None


def test_compiling_commands_fill_the_persistent_cache(tmp_path):
    cache = tmp_path / "jc"
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(GEM_MJX_JAX_CACHE=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    argv = [sys.executable, "-m", "gem_mjx.cli", "bench", "env", "task=pendulum-swingup", "num_envs=2", "steps=5",
            "repeats=1"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert cache.is_dir() and any(cache.iterdir()), "no compiled program was cached"
