"""Rerun recordings: written headless, read back with rerun's chunk reader (RrdReader), and
checked against the rollout and the metrics they were made from; the npz-then-convert path
gives the same recording (``rerun rrd compare``); training with record=true writes them."""

import json
import shutil
import subprocess

import numpy as np
import pytest

rr = pytest.importorskip("rerun")  # the viz extra (the test extra installs it)

import envs  # noqa: E402
from gem_mjx import cli, config  # noqa: E402
from gem_mjx.host import loop, run_dir as run_dir_lib  # noqa: E402
from gem_mjx.host import recording  # noqa: E402
from viz import record, rerun_log  # noqa: E402

# Trains, compiles many programs or starts subprocesses: outside the fast loop (-m "not slow").
pytestmark = pytest.mark.slow


def read_rrd(path) -> dict[str, list]:
    """``{entity path: [record batches]}`` of the recording in ``path``."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream():
        out.setdefault(str(chunk.entity_path), []).append(chunk.to_record_batch())
    return out


def column(batches, name_part: str) -> np.ndarray:
    """Concatenated values of the first column whose name contains ``name_part``."""
    values = []
    for batch in batches:
        names = [n for n in batch.schema.names if name_part in n]
        assert names, (name_part, batch.schema.names)
        values.extend(batch.column(names[0]).to_pylist())
    return values


def rows_on(batches, timeline: str) -> list[int]:
    return [v for b in batches for v in b.column(timeline).to_pylist()] if batches else []


@pytest.fixture(scope="module")
def humanoid_run(tmp_path_factory):
    """A run dir of humanoid-walk (config only, as `gem-mjx train` leaves it before any
    checkpoint) and metrics of a fake training with gate rates, then `gem-mjx record`."""
    root = tmp_path_factory.mktemp("record")
    cfg = config.load(["algo=gem", "preset=tiny", "task=humanoid-walk", "episode_length=40", "seeds=2", "seed=3",
                       f"run_dir={root / 'run'}"])
    run_dir = run_dir_lib.prepare_run_dir(cfg)
    records = [{"step": s, "seed": seed, "wall_s": 1.0, "loss/value": 1.0 / s + seed, "eval/return": s / 10 + seed,
                "gate/bc_rate": 0.5 - s / 1e4, "gate/reg_rate": None if s == 100 else 0.3, "plan/selected_bc_frac": 0.25}
               for s in (100, 200, 300) for seed in (3, 4)]
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    messages = []
    path = recording.record_run(run_dir, episodes=2, seed=4, echo=messages.append)
    return {"run_dir": run_dir, "rrd": path, "records": records, "messages": messages, "cfg": cfg}


def test_record_writes_every_body_with_a_transform_per_step(humanoid_run):
    path = humanoid_run["rrd"]
    assert path == humanoid_run["run_dir"] / "recordings" / "seed4.rrd" and path.stat().st_size > 10_000
    assert any("untrained agent (no checkpoint" in m for m in humanoid_run["messages"])
    entities = read_rrd(path)
    mj_model = envs.make("humanoid-walk").mj_model
    bodies = rerun_log.body_paths(mj_model)
    assert len(bodies) == mj_model.nbody and bodies[1] == "world/torso"
    for e in (0, 1):
        for body in bodies:
            steps = rows_on(entities.get(f"/episode_{e}/{body}", []), "step")
            # frame 0 (the reset) and one per step while the episode lasts (40 steps, or fewer if it fell)
            assert steps == list(range(len(steps))) and 2 <= len(steps) <= 41, (e, body, steps[:3])
        geoms = [p for p in entities if p.startswith(f"/episode_{e}/world") and "/geom_" in p]
        assert len(geoms) >= mj_model.ngeom - 1, geoms  # every visible geom (the floor is one)


def test_reward_and_plan_series_have_one_row_per_step_with_the_logged_values(humanoid_run, tmp_path):
    # Replay the same recording path from a rollout we hold, to compare values.
    cfg = humanoid_run["cfg"]
    from gem_mjx import train

    one = config.apply_mapping(cfg, {"train": {"seeds": 1, "seed": 4}})
    trainer = train.make_train(one, train.make_env(one))
    import jax

    rollout = recording.record_rollout(trainer, trainer.init(4), 0, 2, jax.random.PRNGKey(24_000), "test")
    path = rerun_log.write_recording(tmp_path / "r.rrd", rollout, trainer.env.mj_model)
    entities = read_rrd(path)
    for e in range(2):
        steps = int(rollout.alive[1:, e].sum())
        reward = column(entities[f"/episode_{e}/reward"], "Scalars:scalars")
        assert len(reward) == steps
        np.testing.assert_allclose(np.ravel(reward), rollout.reward[:steps, e], rtol=1e-6)
        for term in rollout.terms:
            assert len(column(entities[f"/episode_{e}/{term}"], "scalars")) == steps
        selected = np.ravel(column(entities[f"/episode_{e}/plan/selected"], "scalars"))
        np.testing.assert_array_equal(selected, rollout.selected[:steps, e])
        for k, name in enumerate(("value_s", "value_bc")):
            values = np.ravel(column(entities[f"/episode_{e}/plan/{name}"], "scalars"))
            np.testing.assert_allclose(values, rollout.branch_values[:steps, e, k], rtol=1e-6)
        means = np.array(column(entities[f"/episode_{e}/plan/first_action_mean/bc"], "scalars"))
        assert means.shape == (steps, envs.make("humanoid-walk").action_size)
    assert set(np.unique(rollout.selected)) <= {0, 1}


def test_training_curves_are_in_the_recording_per_seed(humanoid_run):
    entities = read_rrd(humanoid_run["rrd"])
    for seed in (3, 4):
        expected = [r for r in humanoid_run["records"] if r["seed"] == seed]
        for key in ("loss/value", "eval/return", "gate/bc_rate", "gate/reg_rate", "plan/selected_bc_frac"):
            batches = entities[f"/train/seed_{seed}/{key}"]
            rows = [r for r in expected if r[key] is not None]
            assert rows_on(batches, "env_step") == [r["step"] for r in rows], key
            np.testing.assert_allclose(np.ravel(column(batches, "scalars")), [r[key] for r in rows], rtol=1e-9)


def test_npz_then_convert_gives_the_same_recording(humanoid_run, tmp_path, monkeypatch, capsys):
    run_dir = humanoid_run["run_dir"]
    monkeypatch.setattr(record, "rerun_available", lambda: False)  # as on the GPU machine
    messages = []
    npz = recording.record_run(run_dir, episodes=2, seed=4, out=tmp_path / "gpu.rrd", echo=messages.append)
    assert npz == tmp_path / "gpu.npz" and npz.exists() and not (tmp_path / "gpu.rrd").exists()
    assert any(f"gem-mjx record --from-npz {npz}" in m for m in messages)
    monkeypatch.undo()
    assert cli.main(["record", "--from-npz", str(npz), f"out={tmp_path / 'converted.rrd'}"]) == 0
    rerun = shutil.which("rerun")
    assert rerun, "the rerun CLI comes with rerun-sdk"
    same = subprocess.run([rerun, "rrd", "compare", str(humanoid_run["rrd"]), str(tmp_path / "converted.rrd")],
                          capture_output=True, text=True)
    assert same.returncode == 0, same.stdout[-2000:] + same.stderr[-2000:]
    # ...and compare does tell recordings apart
    other = rerun_log.write_recording(tmp_path / "other.rrd", training=humanoid_run["records"][:2],
                                      training_metrics=["loss/value"])
    differ = subprocess.run([rerun, "rrd", "compare", str(humanoid_run["rrd"]), str(other)], capture_output=True)
    assert differ.returncode != 0


def test_record_refuses_bad_input_with_one_line(humanoid_run, tmp_path, capsys):
    run_dir = humanoid_run["run_dir"]
    assert cli.main(["record", str(run_dir), "seed=9"]) == 2
    assert "seed 9 is not in this run; its seeds are 3..4" in capsys.readouterr().err
    assert cli.main(["record", str(tmp_path)]) == 2
    assert "is not a run dir" in capsys.readouterr().err
    assert cli.main(["record", str(run_dir), "episodes=0"]) == 2
    assert "episodes must be a positive integer" in capsys.readouterr().err
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    assert cli.main(["record", "--from-npz", str(tmp_path / "bad.npz")]) == 2
    assert "is not a gem-mjx rollout .npz" in capsys.readouterr().err


def test_relative_poses_recompose_the_world_poses():
    rng = np.random.default_rng(0)
    mj_model = envs.make("humanoid-walk").mj_model
    xpos = rng.normal(size=(3, mj_model.nbody, 3))
    xquat = rng.normal(size=(3, mj_model.nbody, 4))
    xquat /= np.linalg.norm(xquat, axis=-1, keepdims=True)
    xpos[:, 0], xquat[:, 0] = 0.0, [1, 0, 0, 0]
    t, q = rerun_log.relative_poses(mj_model, xpos, xquat)
    for b in range(1, mj_model.nbody):  # parent pose composed with the relative one
        p = mj_model.body_parentid[b]
        np.testing.assert_allclose(xpos[:, p] + rerun_log._rotate(xquat[:, p], t[:, b]), xpos[:, b], atol=1e-12)
        composed = rerun_log._quat_mul(xquat[:, p], q[:, b])
        np.testing.assert_allclose(np.abs(np.sum(composed * xquat[:, b], axis=-1)), 1.0, atol=1e-12)


def test_training_with_record_writes_a_recording_at_each_evaluation(tmp_path):
    cfg = config.load(["algo=gem", "preset=tiny", "task=cartpole-balance", "episode_length=50", "steps=100",
                       "seed_steps=50", "log_every=50", "eval_every=50", "record=true", f"run_dir={tmp_path / 'run'}"])
    messages = []
    result = loop.train(cfg, echo=messages.append)
    recordings = sorted((result.run_dir / "recordings").glob("*.rrd"))
    assert [p.name for p in recordings] == ["eval_step000000050.rrd", "eval_step000000100.rrd"]
    entities = read_rrd(recordings[-1])
    assert rows_on(entities["/episode_0/world/cart"], "step")[:3] == [0, 1, 2]
    records = [json.loads(line) for line in (result.run_dir / "metrics.jsonl").read_text().splitlines()]
    gated = [r for r in records if r.get("gate/bc_rate") is not None]
    assert gated  # updates ran after the seed phase, so the gates logged rates
    batches = entities["/train/seed_0/gate/bc_rate"]
    assert rows_on(batches, "env_step") == [r["step"] for r in gated]
    np.testing.assert_allclose(np.ravel(column(batches, "scalars")), [r["gate/bc_rate"] for r in gated])
    assert any("wrote" in m and "eval_step000000100.rrd" in m for m in messages)
