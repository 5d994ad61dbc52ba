"""HumanoidBench tasks: all 28 reset and step (six compiled under jit + vmap + scan, 22 traced); 1000-step rollouts.

Six tasks compile and run, one per kind of contact their scenes add (the robot alone, a free
sphere under a board, a free chair, mesh ramps, capsule poles) and the second robot; the
other 22 have one reset and one step of one env traced only (``jax.eval_shape``: shapes and
metric names), since a compile costs 20-50 s per task on a 2-core CPU and the 22 share their
physics with one of the six. The work runs in subprocesses (tests/helpers/humanoidbench_run.py),
two at a time.
"""

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from helpers import optimized_env

import envs

# Trains, compiles many programs or starts subprocesses: outside the fast loop (-m "not slow").
pytestmark = pytest.mark.slow

HELPER = Path(__file__).parent / "helpers" / "humanoidbench_run.py"
TASKS = [f"{robot}-{task}" for robot in ("h1hand", "h1") for task in envs.HUMANOIDBENCH_TASKS]
COMPILED = ["h1hand-stand", "h1hand-balance_hard", "h1hand-sit_hard", "h1hand-slide", "h1hand-pole", "h1-walk"]
OBS = {"h1hand": 151, "h1": 51}
EXTRA_OBS = {"reach": 6, "sit_hard": 13, "balance_simple": 13, "balance_hard": 26}


# The suite's FAST_COMPILE (tests/helpers) for the tasks' 2-step smoke runs and traces: h1hand-maze
# compiles in 55 s instead of 73 (2-core CPU, 2026-12-18). The 1000-step rollouts keep the
# default level, at which they run fast enough to make up for the longer compile: 65 s instead
# of 131 on an empty cache, 38 instead of 114 on a full one.


def _run(args: list[str]) -> list[dict]:
    env = optimized_env() if args[0] == "rollout" else os.environ
    done = subprocess.run([sys.executable, str(HELPER), *args], capture_output=True, text=True, env=env, timeout=1800)
    assert done.returncode == 0, f"{args[:2]} failed:\n{done.stderr[-3000:]}"
    return [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]


@pytest.fixture(scope="session")
def results():
    # The rollouts and the compiled tasks at once; the traced ones after the rollouts.
    jobs = [["rollout", "h1hand-walk"], ["smoke", *COMPILED], ["trace", *(t for t in TASKS if t not in COMPILED)]]
    with ThreadPoolExecutor(max_workers=2) as pool:
        outputs = list(pool.map(_run, jobs))
    smoke = {r["task"]: r for out in outputs[1:] for r in out}
    print("seconds per job item:", {r["task"]: r["seconds"] for out in outputs for r in out})
    return {"rollout": outputs[0][0], "smoke": smoke}


@pytest.mark.parametrize("name", TASKS)
def test_task_resets_and_steps_under_jit_and_vmap(results, name):
    r = results["smoke"][name]
    robot, task = name.split("-", 1)
    obs = OBS[robot] + EXTRA_OBS.get(task, 0)
    assert r["action_size"] == {"h1hand": 61, "h1": 19}[robot]
    assert r["compiled"] == (name in COMPILED)
    assert r["metrics"] and all(k.startswith("reward/") for k in r["metrics"])
    if r["compiled"]:  # NUM_ENVS = 2 envs for 2 steps
        assert r["reset_obs_shape"] == [2, obs] and r["obs_shape"] == [2, 2, obs] and r["reward_shape"] == [2, 2]
        assert r["finite"], name
    else:  # one env, one step
        assert r["reset_obs_shape"] == [obs] and r["obs_shape"] == [obs] and r["reward_shape"] == []


def test_random_actions_make_the_robot_fall_without_blowing_up(results):
    r = results["rollout"]["random"]
    assert len(r["finite"]) == 1000 and all(r["finite"])
    assert min(r["pelvis_z"]) < 0.5 and any(r["done"])  # it falls (walk ends below 0.2 m)
    # No explosion: the robot stays on the ground, never launched or sunk through the floor.
    assert -0.2 < min(r["pelvis_z"]) and max(r["pelvis_z"]) < 1.5 and max(r["head"]) < 2.0


def test_holding_the_keyframe_keeps_h1hand_upright_for_40_steps(results):
    # With constant targets h1hand cannot stand: the keyframe puts its centre of mass above
    # the ankles, 5 cm ahead of the heel edge, and the knees sag under load (kp 300) until it
    # has drifted past the heels; the ankles (kp 40 N m/rad, force-limited to 40 N m, the
    # original's gains) cannot pull it back. It tips backwards after about 55 control steps;
    # the original model with the same foot primitives does the same (docs/humanoidbench.md).
    r = results["rollout"]["hold"]
    assert len(r["finite"]) == 1000 and all(r["finite"])
    head, upright = np.array(r["head"]), np.array(r["upright"])
    assert (head[:40] > 1.5).all() and (upright[:40] > 0.9).all(), (head[:40:5], upright[:40:5])
    assert -0.2 < head.min() and head.max() < 2.0
    # Random actions bring it down faster than holding still does.
    random_head = np.array(results["rollout"]["random"]["head"])
    assert np.argmax(random_head < 1.0) < np.argmax(head < 1.0)


def test_keyframe_targets_with_ankle_feedback_keep_h1hand_upright_for_1000_steps(results):
    # The same targets plus a two-gain ankle feedback that keeps the centre of mass over the
    # middle of the soles (tests/helpers/humanoidbench_run.py): the robot stands the whole
    # episode, so standing is a matter of control, and the model stays sane for 1000 steps.
    r = results["rollout"]["balance"]
    assert len(r["finite"]) == 1000 and all(r["finite"]) and not any(r["done"])
    head, upright, pelvis = np.array(r["head"]), np.array(r["upright"]), np.array(r["pelvis_z"])
    assert (head > 1.55).all() and (upright > 0.95).all(), (head.min(), upright.min())
    # At rest, not drifting: the last 200 steps move the head by less than 2 cm.
    assert np.ptp(head[-200:]) < 0.02 and np.ptp(pelvis[-200:]) < 0.02
