"""The H1 / H1-hand models built in code (envs/robots/h1.py).

Structure and gains are checked against fixed expectations; where HumanoidBench's original MJCF
files are present (its ``humanoid_bench/assets`` folder, placed at ``shared/reference/humanoidbench``
beside this checkout; never needed at run time) the models are also compared with them field by
field and by forward kinematics, otherwise those tests are skipped. The MJX test steps h1hand from
the keyframe with the keyframe joint targets.
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs._mjx import mjx
from envs.robots import h1

REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "humanoidbench"
SIZES = {"h1hand": (76, 75, 61), "h1": (26, 25, 19)}
TASK_SITES = ("head", "imu", "left_hand", "left_foot", "right_foot")


@pytest.fixture(scope="module")
def models():
    return {robot: h1.robot_spec(robot).compile() for robot in h1.ROBOTS}


def _names(m, obj, n):
    return [mujoco.mj_id2name(m, obj, i) for i in range(n)]


def _robot_geoms(m):
    return [i for i in range(m.ngeom) if m.geom_bodyid[i] != 0]


# -- structure ----------------------------------------------------------------------------


@pytest.mark.parametrize("robot", h1.ROBOTS)
def test_sizes_and_standing_qpos(models, robot):
    m = models[robot]
    assert (m.nq, m.nv, m.nu) == SIZES[robot] == h1.robot_size(robot)
    q = h1.standing_qpos(robot)
    assert q.shape == (m.nq,)
    expected = np.zeros(m.nq)
    expected[[2, 3]] = 0.98, 1.0
    for leg in ("left", "right"):
        for joint, value in (("hip_pitch", -0.4), ("knee", 0.8), ("ankle", -0.4)):
            expected[m.jnt_qposadr[m.joint(f"{leg}_{joint}").id]] = value
    np.testing.assert_array_equal(q, expected)
    assert m.body(1).name == "pelvis" and m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert m.joint(0).name == "free_base"
    np.testing.assert_allclose(m.site("left_hand").pos, (0.31, 0, -0.01))
    assert m.body(m.site_bodyid[m.site("left_hand").id]).name == "left_elbow_link"
    for site in ("head", "imu"):
        assert m.body(m.site_bodyid[m.site(site).id]).name == "torso_link"


def test_unknown_robot():
    for fn in (h1.robot_spec, h1.standing_qpos, h1.robot_size):
        with pytest.raises(ValueError, match="unknown robot 'x'; valid robots: h1hand, h1"):
            fn("x")
    with pytest.raises(ValueError, match="unknown robot"):
        h1.add_robot(mujoco.MjSpec(), "x")


# (ctrlrange, kp, kv, force limit) of one actuator per class.
EXPECTED_ACTUATORS = {
    "left_hip_pitch": ((-3.14, 2.53), 200, 5, 200),
    "right_hip_roll": ((-0.43, 0.43), 200, 5, 200),
    "left_knee": ((-0.26, 2.05), 300, 6, 300),
    "right_ankle": ((-0.87, 0.52), 40, 2, 40),
    "torso": ((-2.35, 2.35), 300, 6, 200),
    "left_shoulder_roll": ((-0.34, 3.11), 100, 2, 40),
    "right_shoulder_yaw": ((-4.45, 1.3), 100, 2, 18),
    "left_elbow": ((-1.25, 2.61), 100, 2, 18),
    "left_wrist_yaw": ((-0.15, 1.57), 100, 2, 18),
    "lh_A_WRJ2": ((-0.523599, 0.174533), 10, 0, 10),
    "rh_A_WRJ1": ((-0.698132, 0.488692), 8, 0, 5),
    "lh_A_THJ5": ((-1.0472, 1.0472), 0.4, 0, 3),
    "rh_A_THJ4": ((0, 1.22173), 1, 0, 2),
    "lh_A_THJ2": ((-0.698132, 0.698132), 1.5, 0, 1),
    "rh_A_FFJ0": ((0, 3.1415), 0.5, 0, 1),
    "lh_A_LFJ5": ((0, 0.785398), 1, 0, 1),
}


@pytest.mark.parametrize("robot", h1.ROBOTS)
def test_actuators(models, robot):
    m = models[robot]
    names = _names(m, mujoco.mjtObj.mjOBJ_ACTUATOR, m.nu)
    assert names[:5] == ["left_hip_yaw", "left_hip_roll", "left_hip_pitch", "left_knee",
                         "left_ankle"]
    if robot == "h1hand":
        assert names[15] == "left_wrist_yaw" and names[20] == "right_wrist_yaw"
        assert names[21] == "lh_A_WRJ2" and names[41] == "rh_A_WRJ2" and names[-1] == "rh_A_LFJ0"
    for name, (ctrlrange, kp, kv, force) in EXPECTED_ACTUATORS.items():
        if name not in names:
            assert robot == "h1"
            continue
        a = m.actuator(name)
        np.testing.assert_allclose(a.ctrlrange, ctrlrange)
        np.testing.assert_allclose(a.forcerange, (-force, force))
        np.testing.assert_allclose(a.gainprm[0], kp)
        np.testing.assert_allclose(a.biasprm[:3], (0, -kp, -kv))
    assert m.actuator_ctrllimited.all() and m.actuator_forcelimited.all()
    assert (m.actuator_biastype == mujoco.mjtBias.mjBIAS_AFFINE).all()
    assert (m.actuator_dyntype == mujoco.mjtDyn.mjDYN_NONE).all()


@pytest.mark.parametrize("hand_collisions", (False, True))
def test_collision_convention(hand_collisions):
    m = h1.robot_spec("h1hand", hand_collisions=hand_collisions).compile()
    floor = m.geom("floor").id
    assert (m.geom_contype[floor], m.geom_conaffinity[floor]) == (0, 1)
    np.testing.assert_allclose(m.geom_size[floor], (20, 20, 1))
    assert not m.geom_margin.any() and not m.geom_gap.any()
    assert mujoco.mjtGeom.mjGEOM_CYLINDER not in m.geom_type  # MJX: no cylinder-box pairs
    hand_bodies = {i for i in range(m.nbody) if m.body(i).name.startswith(("lh_", "rh_"))}
    hand_bodies |= {m.body("left_hand").id, m.body("right_hand").id}
    colliding = {}
    for g in _robot_geoms(m):
        if m.geom_contype[g] or m.geom_conaffinity[g]:
            assert (m.geom_contype[g], m.geom_conaffinity[g]) == (1, 0)  # no self-collision
            colliding[m.geom_bodyid[g]] = colliding.get(m.geom_bodyid[g], 0) + 1
    hands = {b: n for b, n in colliding.items() if b in hand_bodies}
    assert hands == ({b: 1 for b in hand_bodies} if hand_collisions else {})
    for foot in ("left_ankle_link", "right_ankle_link"):
        assert colliding[m.body(foot).id] >= 2
    # every body can be drawn, and geoms never change the explicit inertials
    drawn = {m.geom_bodyid[g] for g in _robot_geoms(m) if m.geom_group[g] == 2}
    assert drawn == set(range(1, m.nbody))
    mjx.put_model(m, impl="jax")  # every colliding pair type is one MJX implements
    base = h1.robot_spec("h1hand").compile()
    np.testing.assert_array_equal(m.body_mass, base.body_mass)
    np.testing.assert_array_equal(m.body_inertia, base.body_inertia)


# -- against the reference MJCF -------------------------------------------------------------


def _load_reference(robot):
    """The reference walk model with mesh geoms, meshes and textures removed."""
    path = REFERENCE / "envs" / f"{robot}_pos_walk.xml"
    if not path.exists():
        pytest.skip(f"needs HumanoidBench's original MJCF (its humanoid_bench/assets folder) at {REFERENCE}:"
                    f" {path.name} not found")
    spec = mujoco.MjSpec.from_file(str(path))
    for geom in list(spec.geoms):
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH:
            spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    for texture in list(spec.textures):
        spec.delete(texture)
    textured = set()
    for material in list(spec.materials):
        if any(material.textures):
            textured.add(material.name)
            spec.delete(material)
    for geom in spec.geoms:
        if geom.material in textured:
            geom.material = ""
    return spec


@pytest.fixture(scope="module")
def references():
    return {robot: _load_reference(robot).compile() for robot in h1.ROBOTS}


REFERENCE_MASS = {"h1hand": 53.24, "h1": 51.65}


@pytest.mark.parametrize("robot", h1.ROBOTS)
def test_matches_reference_model(models, references, robot):
    m, ref = models[robot], references[robot]
    np.testing.assert_allclose(m.body_mass.sum(), ref.body_mass.sum(), rtol=1e-12)
    np.testing.assert_allclose(m.body_mass.sum(), REFERENCE_MASS[robot], rtol=1e-3)
    for obj, count in ((mujoco.mjtObj.mjOBJ_BODY, "nbody"), (mujoco.mjtObj.mjOBJ_JOINT, "njnt"),
                       (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu"), (mujoco.mjtObj.mjOBJ_SITE, "nsite"),
                       (mujoco.mjtObj.mjOBJ_TENDON, "ntendon")):
        assert _names(m, obj, getattr(m, count)) == _names(ref, obj, getattr(ref, count)), obj
    for field in ("jnt_type", "jnt_range", "jnt_axis", "jnt_limited", "dof_damping",
                  "dof_armature", "dof_frictionloss", "body_parentid", "body_mass",
                  "body_inertia", "body_ipos", "body_iquat", "actuator_ctrlrange",
                  "actuator_forcerange", "actuator_trntype", "actuator_trnid",
                  "actuator_biastype", "actuator_gear", "wrap_objid", "wrap_prm", "site_pos",
                  "site_bodyid"):
        np.testing.assert_allclose(getattr(m, field), getattr(ref, field), atol=1e-9,
                                   err_msg=field)
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], ref.actuator_gainprm[:, 0])
    np.testing.assert_allclose(m.actuator_biasprm[:, :3], ref.actuator_biasprm[:, :3])
    # body frames: all but the root's position (ours stands at 0.98, the reference's at 2.7)
    np.testing.assert_allclose(m.body_pos[2:], ref.body_pos[2:], atol=1e-9)
    np.testing.assert_allclose(m.body_quat, ref.body_quat, atol=1e-9)


@pytest.mark.parametrize("robot", h1.ROBOTS)
def test_matches_reference_kinematics(models, references, robot):
    m, ref = models[robot], references[robot]
    d, dref = mujoco.MjData(m), mujoco.MjData(ref)
    rng = np.random.default_rng(0)
    lo, hi = m.jnt_range[1:, 0], m.jnt_range[1:, 1]
    torso = m.body("torso_link").id
    for _ in range(20):
        quat = rng.normal(size=4)
        qpos = np.concatenate([rng.uniform(-2, 2, 3), quat / np.linalg.norm(quat),
                               rng.uniform(lo, hi)])
        d.qpos[:] = dref.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        mujoco.mj_kinematics(ref, dref)
        for site in TASK_SITES:
            np.testing.assert_allclose(d.site(site).xpos, dref.site(site).xpos, atol=1e-5,
                                       err_msg=site)
        np.testing.assert_allclose(d.xmat[torso, 8], dref.xmat[torso, 8], atol=1e-5)
        np.testing.assert_allclose(d.xpos, dref.xpos, atol=1e-5)


def _keyframe_ctrl(m, robot="h1hand"):
    """Position targets equal to the keyframe's joint (and tendon) positions."""
    d = mujoco.MjData(m)
    d.qpos[:] = h1.standing_qpos(robot)
    mujoco.mj_forward(m, d)
    return np.clip(d.actuator_length, *m.actuator_ctrlrange.T)


def _head_heights(m, qpos, ctrl, steps=100, substeps=10):
    d = mujoco.MjData(m)
    d.qpos[:], d.ctrl[:] = qpos, ctrl
    heights = []
    for _ in range(steps):
        mujoco.mj_step(m, d, substeps)
        heights.append(d.site("head").xpos[2])
    return np.array(heights)


def test_standing_dynamics_match_reference(models, references):
    """Same standing dynamics as the reference robot given our feet (MuJoCo, 100 iterations).

    The reference collides with foot meshes, which are not available: its feet get our sole
    capsules. Everything else (inertias, gains, damping) is the reference's own.
    """
    m, ref_spec = models["h1hand"], _load_reference("h1hand")
    for side in ("left", "right"):
        ankle = m.body(f"{side}_ankle_link").id
        for g in _robot_geoms(m):
            if m.geom_bodyid[g] == ankle and m.geom_contype[g]:
                ref_spec.body(f"{side}_ankle_link").add_geom(
                    type=mujoco.mjtGeom(m.geom_type[g]), size=m.geom_size[g], pos=m.geom_pos[g],
                    quat=m.geom_quat[g], mass=0, density=0)
    ref = ref_spec.compile()
    mine = h1.robot_spec("h1hand").compile()
    mine.opt.iterations, mine.opt.ls_iterations = ref.opt.iterations, ref.opt.ls_iterations
    ctrl = _keyframe_ctrl(m)
    ours = _head_heights(mine, h1.standing_qpos("h1hand"), ctrl, steps=60)
    theirs = _head_heights(ref, ref.key("qpos0").qpos, ctrl, steps=60)
    np.testing.assert_allclose(ours, theirs, atol=1e-4)


# -- MJX ----------------------------------------------------------------------------------


@pytest.mark.slow  # compiles a full rollout or a train chunk
def test_h1hand_keyframe_targets_in_mjx(models):
    """MJX with the few-iteration solver: no NaN, and the same motion as a 100-iteration solve.

    With constant keyframe targets H1 does not balance: the knees sag under the weight, the
    body leans back and tips over the heels after ~1.4 s (about 70 control steps), exactly as
    the reference robot does (test above). The PD gains are too soft to hold it, whatever the
    solver. So "standing" is checked over the first 60 control steps (1.2 s); the rest of
    the 100 steps must stay finite.
    """
    m = models["h1hand"]
    qpos, ctrl = h1.standing_qpos("h1hand"), _keyframe_ctrl(m)
    mx = mjx.put_model(m, impl="jax")
    head, torso = m.site("head").id, m.body("torso_link").id
    d0 = mjx.make_data(mx).replace(qpos=jnp.asarray(qpos, jnp.float32),
                                   ctrl=jnp.asarray(ctrl, jnp.float32))

    @jax.jit
    def rollout(d):
        def control_step(d, _):
            d, _ = jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), d, None, length=10)
            return d, (d.site_xpos[head, 2], d.xmat[torso, 2, 2])
        return jax.lax.scan(control_step, d, None, length=100)

    d, (heights, upright) = rollout(d0)
    heights, upright = np.asarray(heights), np.asarray(upright)
    assert np.isfinite(np.asarray(d.qpos)).all() and np.isfinite(np.asarray(d.qvel)).all()
    assert np.isfinite(heights).all()
    assert (heights[:60] > 1.45).all() and (upright[:60] > 0.9).all(), heights[:60].min()

    accurate = h1.robot_spec("h1hand").compile()
    accurate.opt.iterations, accurate.opt.ls_iterations = 100, 50
    expected = _head_heights(accurate, qpos, ctrl, steps=60)
    np.testing.assert_allclose(heights[:60], expected, atol=2e-3)
