"""Every algorithm variant trains briefly on CPU; structure of the ablations (GEM-MPC issue).

Each of the eight configs trains ``preset=tiny`` on cartpole-swingup for 400 steps (200 of
them with updates) in a subprocess (tests/helpers/variant_run.py), two at a time, at XLA's
lowest CPU optimization level (the suite's, conftest.py): compiling the eight programs is most
of the cost, and the tiny model runs fast enough at that level. Cold, alone on the 2-core CPU (2026-12-22): 6.3 min,
against 11.3 at the default level and 13 with ``preset=cpu`` (2026-12-18).
"""

import json
import math
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from gem_mjx import config

# Trains, compiles many programs or starts subprocesses: outside the fast loop (-m "not slow").
pytestmark = pytest.mark.slow

VARIANTS = ["gem", "gem_no_gpd", "gem_only_pi_s", "gem_only_pi_bc", "pompc", "pompc_lr", "bmpc", "tdmpc2"]
HELPER = Path(__file__).parent / "helpers" / "variant_run.py"


def _run(algo: str) -> dict:
    done = subprocess.run([sys.executable, str(HELPER), algo], capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, f"{algo} failed:\n{done.stderr[-3000:]}"
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="session")
def runs():
    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(zip(VARIANTS, pool.map(_run, VARIANTS)))


def test_every_shipped_algo_config_is_covered():
    assert sorted(VARIANTS) == config.algo_config_names()


@pytest.mark.parametrize("algo", VARIANTS)
def test_variant_trains_with_finite_losses_and_gate_rates_in_unit_interval(runs, algo):
    run = runs[algo]
    assert run["algo"] == algo and run["params_finite"]
    last = run["chunks"][-1]
    assert last["train/updates"][0] > 0
    for key, values in last.items():
        if key.startswith(("loss/", "kl/", "value/", "grad_norm/")):
            assert all(math.isfinite(v) for v in values), (key, values)
        if key.startswith("gate/") and key.endswith(("_rate", "_plan_rank")):
            assert all(0.0 <= v <= 1.0 for v in values), (key, values)
    assert any(k.startswith("plan/value") for k in last)


def test_gem_plans_with_two_branches_and_logs_what_each_found(runs):
    run = runs["gem"]
    assert run["plan_mean_shape"][2] == 2  # [seeds, envs, branches, H, A]
    assert run["policy_roles"] == ["s", "reg", "bc"] and run["q_roles"] == ["s", "bc"]
    assert run["q_heads"] == 2 * config.load(["preset=tiny"]).model.num_q  # Q_s and Q_bc stacked
    last = run["chunks"][-1]
    assert 0.0 <= last["plan/selected_bc_frac"][0] <= 1.0
    for key in ("plan/value_s", "plan/value_bc", "gate/bc_rate", "gate/reg_rate", "kl/pi_s_reg", "kl/reg_plan",
                "kl/bc_plan", "loss/value", "loss/value_bc", "loss/pi", "loss/pi_reg", "loss/pi_bc"):
        assert key in last, key
    # The gates really gate: at this stage of learning, some stored plans pass and some fail.
    assert 0.0 < last["gate/bc_rate"][0] < 1.0 and 0.0 < last["gate/reg_rate"][0] < 1.0
    # Their statistics are those of the sampled actions' Q values: a rank in [0, 1], a spread >= 0.
    for role in ("bc", "reg"):
        assert 0.0 <= last[f"gate/{role}_plan_rank"][0] <= 1.0 and last[f"gate/{role}_sample_spread"][0] >= 0.0
        assert np.isfinite(last[f"gate/{role}_plan_advantage"][0])


def test_gem_without_gpd_distills_every_target(runs):
    for chunk in runs["gem_no_gpd"]["chunks"][1:]:
        assert chunk["gate/bc_rate"] == [1.0] and chunk["gate/reg_rate"] == [1.0]
        assert not any(key.endswith(("_plan_rank", "_plan_advantage", "_sample_spread")) for key in chunk)


@pytest.mark.parametrize("algo,roles,q_roles", [
    ("gem_only_pi_s", ["s", "reg"], ["s"]),
    ("gem_only_pi_bc", ["bc"], ["bc"]),
    ("pompc", ["s", "reg"], ["s"]),
    ("pompc_lr", ["s", "reg"], ["s"]),
    ("bmpc", ["bc"], ["bc"]),
    ("tdmpc2", ["s"], ["s"]),
])
def test_single_policy_variants_plan_with_one_branch(runs, algo, roles, q_roles):
    run = runs[algo]
    assert run["plan_mean_shape"][2] == 1
    assert run["policy_roles"] == roles and run["q_roles"] == q_roles
    last = run["chunks"][-1]
    assert "plan/selected_bc_frac" not in last and "plan/value" in last
    assert ("gate/bc_rate" in last) == ("bc" in roles)
    assert ("gate/reg_rate" in last) == ("reg" in roles)


def test_gated_ablations_gate_and_ungated_baselines_do_not(runs):
    assert runs["gem_only_pi_s"]["chunks"][-1]["gate/reg_rate"][0] < 1.0
    assert runs["gem_only_pi_bc"]["chunks"][-1]["gate/bc_rate"][0] < 1.0
    for algo, key in (("pompc", "gate/reg_rate"), ("pompc_lr", "gate/reg_rate"), ("bmpc", "gate/bc_rate")):
        assert runs[algo]["chunks"][-1][key] == [1.0]


@pytest.mark.parametrize("algo", VARIANTS)
def test_pretraining_trains_only_the_world_model_and_q_and_never_reanalyzes(runs, algo):
    """The first chunk is the seed phase and its pretraining updates: the paper (and BMPC) train
    the world model and the Q functions there; TD-MPC2 trains its policy too. Lazy reanalyze
    (pompc_lr, bmpc) would re-plan and mark rows as planned: it waits for pretraining to end."""
    run = runs[algo]
    pre = run["after_pretraining"]
    assert pre["updates"] == run["pretrain_updates"] == run["seed_steps"] > 0
    assert pre["policies_changed"] == (algo == "tdmpc2")
    assert pre["planned_rows"] == 0
