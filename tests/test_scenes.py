"""HumanoidBench scenes (envs/robots/scenes.py): structure, MJX acceptance, and agreement with
HumanoidBench's original MJCF files where they are present (its ``humanoid_bench/assets`` folder,
placed at ``shared/reference/humanoidbench`` beside this checkout; skipped otherwise)."""

from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs._mjx import mjx
from envs.robots import scenes

REF = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "humanoidbench"
GEOM = mujoco.mjtObj.mjOBJ_GEOM
WALK_ROOT = np.array([0.0, 0.0, 0.98, 1.0, 0.0, 0.0, 0.0])
SCENE_TASKS = ("hurdle", "crawl", "maze", "sit_simple", "sit_hard", "balance_simple",
               "balance_hard", "stair", "slide", "pole")


def _bare_spec() -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[20, 20, 1],
                            contype=0, conaffinity=1)
    return spec


def _build(task):
    spec = _bare_spec()
    info = scenes.add_scene(spec, task)
    return spec, spec.compile(), info


def _names(model, prefix):
    names = [mujoco.mj_id2name(model, GEOM, g) for g in range(model.ngeom)]
    return [n for n in names if n and n.startswith(prefix)]


def test_unknown_task():
    with pytest.raises(ValueError, match=r"unknown task 'x'; valid tasks: stand, walk, run, "):
        scenes.add_scene(_bare_spec(), "x")


@pytest.mark.parametrize("task", scenes.TASKS)
def test_scene_compiles_and_follows_conventions(task):
    _, model, info = _build(task)
    assert info.task == task
    mjx.put_model(model, impl="jax")

    # every scene geom is named, drawable, and follows the contact convention
    assert model.ngeom == 1 + len(info.geoms)
    assert len(set(info.geoms)) == len(info.geoms)
    free_ids = {model.body(b).id for b in info.free_bodies}
    for name in info.geoms:
        g = model.geom(name)
        assert g.margin[0] == 0 and g.gap[0] == 0
        assert g.rgba[3] > 0
        free = int(g.bodyid[0]) in free_ids
        assert (g.contype[0], g.conaffinity[0]) == ((1, 1) if free else (0, 1)), name
    assert set(info.penalty_geoms) <= set(info.geoms)

    # free bodies: one freejoint each, keyframe qpos 7 per body and equal to the model's qpos0
    assert len(info.free_body_qpos) == 7 * len(info.free_bodies) == model.nq
    for b in info.free_bodies:
        assert model.body_jntnum[model.body(b).id] == 1
    np.testing.assert_allclose(model.qpos0, info.free_body_qpos)
    for b in info.static_bodies + info.mocap_bodies:
        assert model.body_jntnum[model.body(b).id] == 0
    for s in info.sites:
        model.site(s)


def test_counts_and_penalty_sets():
    _, m, info = _build("hurdle")
    assert len(_names(m, "hurdle_")) == 10
    assert info.penalty_geoms == ("left_barrier_collision", "right_barrier_collision",
                                  "behind_barrier_collision")
    _, m, info = _build("maze")
    assert len(_names(m, "block_collision_")) == 30
    assert set(info.penalty_geoms) == set(_names(m, "block_collision_"))
    assert len(info.sites) == 4
    _, m, info = _build("pole")
    poles = _names(m, "pole_r")
    assert len(poles) == 144 and set(info.penalty_geoms) == set(poles)
    assert all(m.geom(p).type[0] == mujoco.mjtGeom.mjGEOM_CAPSULE for p in poles)
    np.testing.assert_allclose(m.geom("pole_r1_c1").size[:2], [0.05, 1.0])
    _, m, _ = _build("stair")
    assert len(_names(m, "stair_")) == 20 + 3
    _, m, _ = _build("slide")
    assert len(_names(m, "ramp_")) == 9 and m.nmesh == 1
    assert len(_build("crawl")[2].geoms) == 3
    for task in scenes.TASKS:
        if task not in ("hurdle", "maze", "pole"):
            assert _build(task)[2].penalty_geoms == ()
    assert _build("sit_hard")[2].free_bodies == ("chair",)
    assert _build("balance_simple")[2].free_bodies == ("stand_board",)
    assert _build("balance_hard")[2].free_bodies == ("stand_board", "rolling_pivot")


# --- comparison with the reference MJCF ----------------------------------------------------

def _reference_spec(task):
    """The reference env XML with file-backed meshes, textures and their users removed."""
    spec = mujoco.MjSpec.from_file(str(REF / "envs" / f"h1hand_pos_{task}.xml"))
    for g in list(spec.geoms):
        if g.type == mujoco.mjtGeom.mjGEOM_MESH and spec.mesh(g.meshname).file:
            spec.delete(g)
    for mesh in list(spec.meshes):
        if mesh.file:
            spec.delete(mesh)
    gone = set()
    for tex in list(spec.textures):
        if tex.file:
            gone.add(tex.name)
            spec.delete(tex)
    for mat in spec.materials:
        mat.textures = ["" if t in gone else t for t in mat.textures]
    return spec


def _scene_geoms(model, data, skip_root=None):
    """World pose/size of each colliding non-floor geom outside the robot tree, as sortable keys."""
    out = []
    for g in range(model.ngeom):
        if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue
        if skip_root is not None and model.body_rootid[model.geom_bodyid[g]] == skip_root:
            continue
        if mujoco.mj_id2name(model, GEOM, g) == "floor":
            continue
        gtype = int(model.geom_type[g])
        if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:  # our poles are capsules of the same size
            gtype = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
        if gtype == mujoco.mjtGeom.mjGEOM_MESH:
            mid = model.geom_dataid[g]
            start = model.mesh_vertadr[mid]
            v = model.mesh_vert[start:start + model.mesh_vertnum[mid]]
            world = data.geom_xpos[g] + v @ data.geom_xmat[g].reshape(3, 3).T
            key = sorted(map(tuple, np.round(world, 5)))
        else:
            key = [tuple(np.round(data.geom_xpos[g], 6)), tuple(np.round(model.geom_size[g], 6)),
                   tuple(np.round(data.geom_xmat[g], 6))]
        out.append((gtype, str(key), tuple(model.geom_friction[g]), int(model.geom_condim[g])))
    return sorted(out)


@pytest.fixture(scope="module")
def reference():
    if not REF.exists():
        pytest.skip(f"needs HumanoidBench's original MJCF (its humanoid_bench/assets folder, with"
                    f" envs/h1hand_pos_<task>.xml) at {REF}")
    walk = _reference_spec("walk").compile()
    return {"robot_nq": walk.nq, "walk_key": walk.key_qpos[0].copy()}


@pytest.mark.parametrize("task", scenes.TASKS)
def test_matches_reference(task, reference):
    rm = _reference_spec(task).compile()
    rd = mujoco.MjData(rm)
    mujoco.mj_resetDataKeyframe(rm, rd, 0)
    mujoco.mj_kinematics(rm, rd)
    _, m, info = _build(task)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)

    ref_geoms = _scene_geoms(rm, rd, skip_root=rm.body("pelvis").id)
    assert _scene_geoms(m, d) == ref_geoms
    assert bool(ref_geoms) == (task in SCENE_TASKS)

    # keyframe: robot root / joints versus walk's, then the free bodies' qpos
    nq, key, walk = reference["robot_nq"], rm.key_qpos[0], reference["walk_key"]
    assert rm.nq == nq + len(info.free_body_qpos)
    np.testing.assert_allclose(info.free_body_qpos, key[nq:])
    if np.array_equal(key[:7], walk[:7]):
        assert info.robot_root_qpos is None
    else:
        np.testing.assert_allclose(info.robot_root_qpos, key[:7])
    diffs = {int(i): float(key[i]) for i in np.nonzero(key[7:nq] != walk[7:nq])[0] + 7}
    assert info.robot_joint_qpos_overrides == diffs

    for b in info.free_bodies + info.static_bodies:
        np.testing.assert_allclose(d.xpos[m.body(b).id], rd.xpos[rm.body(b).id])
    for b in info.free_bodies:  # mass and inertia, compared as world-frame tensors
        i, j = m.body(b).id, rm.body(b).id
        np.testing.assert_allclose(m.body_mass[i], rm.body_mass[j], rtol=1e-9)
        np.testing.assert_allclose(d.xipos[i], rd.xipos[j], atol=1e-9)

        def tensor(model, data, k):
            r = data.ximat[k].reshape(3, 3)
            return r @ np.diag(model.body_inertia[k]) @ r.T
        np.testing.assert_allclose(tensor(m, d, i), tensor(rm, rd, j), atol=1e-9)
    if task == "maze":
        for s in info.sites:
            np.testing.assert_allclose(d.site_xpos[m.site(s).id], rd.site_xpos[rm.site(s).id])
    if task == "slide":  # the inline ramp mesh's raw vertices
        ref_spec = _reference_spec(task)  # keep the spec alive: uservert is a view into it
        ref_vert = np.array(ref_spec.mesh("slide").uservert).reshape(-1, 3)
        np.testing.assert_allclose(ref_vert, np.array(scenes.RAMP_VERTICES))


# --- MJX contact with the ramp mesh ----------------------------------------------------------

def test_capsule_rests_on_ramp_under_mjx():
    spec = _bare_spec()
    scenes.add_scene(spec, "slide")
    spec.option.timestep = 0.005
    x0, r = 3.0, 0.05
    surface = lambda x: 1.75 * (x - 0.3) / 5.0  # noqa: E731  (rising face of ramp_0)
    z0 = surface(x0) + 0.1
    body = spec.worldbody.add_body(name="probe", pos=[x0, 0, z0],
                                   quat=[np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0])
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[r, 0.1, 0], contype=1,
                  conaffinity=0, margin=0, gap=0)
    model = spec.compile()
    mx = mjx.put_model(model, impl="jax")
    dx = mjx.make_data(model, impl="jax")

    @jax.jit
    def run(dx):
        return jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), dx, None, length=60)[0]

    qpos = np.asarray(run(dx).qpos)
    x, z = qpos[0], qpos[2]
    assert z < z0 - 0.02  # it fell onto the ramp ...
    assert z > surface(x) + 0.8 * r  # ... and rests on its surface (not through it)
    assert bool(jnp.isfinite(qpos).all())
