"""Unitree H1 humanoid ("h1", 19 actuators) and H1 with two Shadow-type hands ("h1hand", 61).

The models are built in code with ``mujoco.MjSpec`` from the tables below. Their physical
numbers (body offsets and orientations, inertials, joint axes, ranges, damping, armature and
frictionloss, actuator ranges, gains and force limits, site positions) are those of the
HumanoidBench robots (H1 from Unitree, the hands from the MuJoCo Menagerie Shadow hand), with
the reference's default classes resolved into explicit values. Body, joint, tendon, actuator
and site names, and their order, are the reference's, so the qpos layout and the action order
match it: h1hand has nq 76, nv 75, nu 61 (19 body + 2 wrist-yaw + 2 x 20 hand actuators);
h1 has nq 26, nv 25, nu 19.

Deviations from the reference, and why:

- Collision geometry: the reference collides with the link meshes (not shipped, and slow in
  MJX). Here every link that can touch the world has a few primitives instead: two capsules
  along each sole, capsules for pelvis, thighs, shins, upper arms and forearms, a sphere at
  the forearm's end, a box for the torso, a sphere for the head. The reference's only
  primitive, the hip-yaw cylinder, becomes a sphere of the same radius, because MJX cannot
  collide cylinders with boxes (stairs, hurdles, walls). All collision geoms have mass 0 and
  density 0, margin and gap 0; inertials are explicit, so dynamics do not depend on them.
- No self-collision: robot collision geoms are contype 1 / conaffinity 0 and the floor is
  contype 0 / conaffinity 1, so the robot touches the world but never itself (the reference
  lets links collide with each other; without meshes those contacts are meaningless and cost
  MJX a large number of pairs). The reference's contact excludes are therefore not needed.
- Hands: by default hand links have visual geoms only (no contacts); with
  ``hand_collisions=True`` each hand link gets one small capsule/box/sphere (the reference's
  hand primitives merged, the finger-tip meshes replaced by capsules) with the hand's
  soft-contact solref/solimp. The benchmark notes MJX is about 30x slower with hand contacts.
- Every body has a rough visual primitive (group 2, no contacts) so that it can be drawn.
- Solver: Newton with 3 iterations and 5 line-search iterations (:data:`ITERATIONS`,
  :data:`LS_ITERATIONS`) instead of 100/50: from the keyframe, MJX's head-height trajectory
  matches a 100/50 solve to < 1e-6 m (tests/test_h1_robot.py); in MuJoCo 2 iterations gave
  nearly the same motion, 1 a different one. Dense Jacobian: nv 75 would pick sparse, and
  dense was ~6% faster in MJX on an H100. ``eulerdamp`` stays enabled as in the reference:
  MJX's JAX backend implements it (implicit joint damping, good for the light finger links:
  damping 0.05, armature 2e-4).
- Not built: cameras, sensors (the tasks read the data directly), materials and textures. The
  pelvis body sits at z 0.98 instead of 2.7, so ``qpos0`` is the standing pose. h1's empty
  ``left_hand`` / ``right_hand`` marker bodies have no geom.

Note: with constant targets equal to the keyframe pose the robot does not stay up: the PD
gains let the knees sag, the body leans back and tips over its heels after about 1.4 s. The
reference robot does the same (same numbers; checked with these feet); balance is learned.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import mujoco
import numpy as np

ROBOTS = ("h1hand", "h1")

ITERATIONS = 3
LS_ITERATIONS = 5
TIMESTEP = 0.002

Vec = tuple[float, float, float]
Quat = tuple[float, float, float, float]
_ID: Quat = (1.0, 0.0, 0.0, 0.0)
_X: Vec = (1.0, 0.0, 0.0)
_Y: Vec = (0.0, 1.0, 0.0)
_Z: Vec = (0.0, 0.0, 1.0)
_NX: Vec = (-1.0, 0.0, 0.0)
_NY: Vec = (0.0, -1.0, 0.0)
_NZ: Vec = (0.0, 0.0, -1.0)


class _Link(NamedTuple):
    """One body with its explicit inertial and (optionally) one hinge joint."""

    name: str
    parent: str | None  # None: the root, attached to the world with the free joint
    pos: Vec
    quat: Quat
    mass: float
    ipos: Vec
    iquat: Quat
    inertia: Vec  # principal moments, in the iquat frame
    joint: str | None = None
    axis: Vec = _Z
    range: tuple[float, float] = (0.0, 0.0)
    damping: float = 1.0  # H1 joint defaults
    armature: float = 0.1
    frictionloss: float = 0.0


# ----------------------------------------------------------------------------------------
# H1 body: bodies in tree order (joint order follows).

_H1_LINKS = (
    _Link("pelvis", None, (0, 0, 0.98), _ID, 5.39, (-0.0002, 4e-05, -0.04522),
          (0.498303, 0.499454, -0.500496, 0.501741), (0.0490211, 0.0445821, 0.00824619)),
    # left leg
    _Link("left_hip_yaw_link", "pelvis", (0, 0.0875, -0.1742), _ID, 2.244,
          (-0.04923, 0.0001, 0.0072), (0.69699, 0.219193, 0.233287, 0.641667),
          (0.00304494, 0.00296885, 0.00189201), "left_hip_yaw", _Z, (-0.43, 0.43)),
    _Link("left_hip_roll_link", "left_hip_yaw_link", (0.039468, 0, 0), _ID, 2.232,
          (-0.0058, -0.00319, -9e-05), (0.0438242, 0.70721, -0.0729075, 0.701867),
          (0.00243264, 0.00225325, 0.00205492), "left_hip_roll", _X, (-0.43, 0.43)),
    _Link("left_hip_pitch_link", "left_hip_roll_link", (0, 0.11536, 0), _ID, 4.152,
          (0.00746, -0.02346, -0.08193), (0.979828, 0.0513522, -0.0169854, -0.192382),
          (0.0829503, 0.0821457, 0.00510909), "left_hip_pitch", _Y, (-3.14, 2.53)),
    _Link("left_knee_link", "left_hip_pitch_link", (0, 0, -0.4), _ID, 1.721,
          (-0.00136, -0.00512, -0.1384), (0.626132, -0.034227, -0.0416277, 0.777852),
          (0.0125237, 0.0123104, 0.0019428), "left_knee", _Y, (-0.26, 2.05)),
    _Link("left_ankle_link", "left_knee_link", (0, 0, -0.4), _ID, 0.552448,
          (0.048568, 0, -0.045609), (0.489385, 0.510394, 0.510394, 0.489385),
          (0.00362, 0.00355701, 0.000149987), "left_ankle", _Y, (-0.87, 0.52)),
    # right leg
    _Link("right_hip_yaw_link", "pelvis", (0, -0.0875, -0.1742), _ID, 2.244,
          (-0.04923, -0.0001, 0.0072), (0.641667, 0.233287, 0.219193, 0.69699),
          (0.00304494, 0.00296885, 0.00189201), "right_hip_yaw", _Z, (-0.43, 0.43)),
    _Link("right_hip_roll_link", "right_hip_yaw_link", (0.039468, 0, 0), _ID, 2.232,
          (-0.0058, 0.00319, -9e-05), (-0.0438242, 0.70721, 0.0729075, 0.701867),
          (0.00243264, 0.00225325, 0.00205492), "right_hip_roll", _X, (-0.43, 0.43)),
    _Link("right_hip_pitch_link", "right_hip_roll_link", (0, -0.11536, 0), _ID, 4.152,
          (0.00746, 0.02346, -0.08193), (0.979828, -0.0513522, -0.0169854, 0.192382),
          (0.0829503, 0.0821457, 0.00510909), "right_hip_pitch", _Y, (-3.14, 2.53)),
    _Link("right_knee_link", "right_hip_pitch_link", (0, 0, -0.4), _ID, 1.721,
          (-0.00136, 0.00512, -0.1384), (0.777852, -0.0416277, -0.034227, 0.626132),
          (0.0125237, 0.0123104, 0.0019428), "right_knee", _Y, (-0.26, 2.05)),
    _Link("right_ankle_link", "right_knee_link", (0, 0, -0.4), _ID, 0.552448,
          (0.048568, 0, -0.045609), (0.489385, 0.510394, 0.510394, 0.489385),
          (0.00362, 0.00355701, 0.000149987), "right_ankle", _Y, (-0.87, 0.52)),
    # torso (its frame coincides with the pelvis frame; the joint yaws it)
    _Link("torso_link", "pelvis", (0, 0, 0), _ID, 17.789, (0.000489, 0.002797, 0.20484),
          (0.999989, -0.00130808, -0.00282289, -0.00349105), (0.487315, 0.409628, 0.127837),
          "torso", _Z, (-2.35, 2.35)),
    # left arm
    _Link("left_shoulder_pitch_link", "torso_link", (0.0055, 0.15535, 0.42999),
          (0.976296, 0.216438, 0, 0), 1.033, (0.005045, 0.053657, -0.015715),
          (0.814858, 0.579236, -0.0201072, -0.00936488), (0.00129936, 0.000987113, 0.000858198),
          "left_shoulder_pitch", _Y, (-2.87, 2.87)),
    _Link("left_shoulder_roll_link", "left_shoulder_pitch_link", (-0.0055, 0.0565, -0.0165),
          (0.976296, -0.216438, 0, 0), 0.793, (0.000679, 0.00115, -0.094076),
          (0.732491, 0.00917179, 0.0766656, 0.676384), (0.00170388, 0.00158256, 0.00100336),
          "left_shoulder_roll", _X, (-0.34, 3.11)),
    _Link("left_shoulder_yaw_link", "left_shoulder_roll_link", (0, 0, -0.1343), _ID, 0.839,
          (0.01365, 0.002767, -0.16266), (0.703042, -0.0331229, -0.0473362, 0.708798),
          (0.00408038, 0.00370367, 0.000622687), "left_shoulder_yaw", _Z, (-1.3, 4.45)),
    _Link("left_elbow_link", "left_shoulder_yaw_link", (0.0185, 0, -0.198), _ID, 0.669,
          (0.15908, -0.000144, -0.015776), (0.0765232, 0.720327, 0.0853116, 0.684102),
          (0.00601829, 0.00600579, 0.000408305), "left_elbow", _Y, (-1.25, 2.61)),
    # right arm
    _Link("right_shoulder_pitch_link", "torso_link", (0.0055, -0.15535, 0.42999),
          (0.976296, -0.216438, 0, 0), 1.033, (0.005045, -0.053657, -0.015715),
          (0.579236, 0.814858, 0.00936488, 0.0201072), (0.00129936, 0.000987113, 0.000858198),
          "right_shoulder_pitch", _Y, (-2.87, 2.87)),
    _Link("right_shoulder_roll_link", "right_shoulder_pitch_link", (-0.0055, -0.0565, -0.0165),
          (0.976296, 0.216438, 0, 0), 0.793, (0.000679, -0.00115, -0.094076),
          (0.676384, 0.0766656, 0.00917179, 0.732491), (0.00170388, 0.00158256, 0.00100336),
          "right_shoulder_roll", _X, (-3.11, 0.34)),
    _Link("right_shoulder_yaw_link", "right_shoulder_roll_link", (0, 0, -0.1343), _ID, 0.839,
          (0.01365, -0.002767, -0.16266), (0.708798, -0.0473362, -0.0331229, 0.703042),
          (0.00408038, 0.00370367, 0.000622687), "right_shoulder_yaw", _Z, (-4.45, 1.3)),
    _Link("right_elbow_link", "right_shoulder_yaw_link", (0.0185, 0, -0.198), _ID, 0.669,
          (0.15908, 0.000144, -0.015776), (-0.0765232, 0.720327, -0.0853116, 0.684102),
          (0.00601829, 0.00600579, 0.000408305), "right_elbow", _Y, (-1.25, 2.61)),
)

# Position-actuator classes of the body joints: kp, kv, force limit (symmetric).
_H1_GAINS = {
    "hip": (200.0, 5.0, 200.0),
    "knee": (300.0, 6.0, 300.0),
    "ankle": (40.0, 2.0, 40.0),
    "torso": (300.0, 6.0, 200.0),
    "shoulder1": (100.0, 2.0, 40.0),
    "shoulder2": (100.0, 2.0, 18.0),
    "elbow": (100.0, 2.0, 18.0),
    "wrist_yaw": (100.0, 2.0, 18.0),
}
# Joint name without its side prefix -> actuator class.
_H1_CLASS = {
    "hip_yaw": "hip", "hip_roll": "hip", "hip_pitch": "hip", "knee": "knee", "ankle": "ankle",
    "torso": "torso", "shoulder_pitch": "shoulder1", "shoulder_roll": "shoulder1",
    "shoulder_yaw": "shoulder2", "elbow": "elbow", "wrist_yaw": "wrist_yaw",
}

# h1 ends each arm in an empty marker body; h1hand mounts the hand there (a 1 g body with the
# wrist-yaw joint). The axis of the right wrist yaw is flipped.
_HAND_MOUNT_POS: Vec = (0.169, 0.0, -0.02912)
_HAND_MOUNT_QUAT: Quat = (0.0, 1.0, 0.0, 1.0)  # forearm x -> hand z
_MARKER_POS: Vec = (0.31, 0.0, -0.01)

# ----------------------------------------------------------------------------------------
# Shadow hand. Values are the right hand's; the left hand is its mirror image in x (body
# positions from the palm on, joint axes as listed, shapes).

# Joint kind: range, damping. All hand joints: armature 2e-4, frictionloss 0.01.
_HAND_JOINTS = {
    "wrist_y": ((-0.523599, 0.174533), 0.5),
    "wrist_x": ((-0.698132, 0.488692), 0.5),
    "thbase": ((-1.0472, 1.0472), 0.05),
    "thproximal": ((0.0, 1.22173), 0.05),
    "thhub": ((-0.20944, 0.20944), 0.05),
    "thmiddle": ((-0.698132, 0.698132), 0.05),
    "thdistal": ((-0.261799, 1.5708), 0.05),
    "metacarpal": ((0.0, 0.785398), 0.05),
    "knuckle": ((-0.349066, 0.349066), 0.05),
    "proximal": ((-0.261799, 1.5708), 0.05),
    "middle_distal": ((0.0, 1.5708), 0.05),
}
_HAND_ARMATURE = 0.0002
_HAND_FRICTIONLOSS = 0.01
# Joint kind: actuator kp, force limit (kv 0; target range = joint range).
_HAND_GAINS = {
    "wrist_y": (10.0, 10.0), "wrist_x": (8.0, 5.0), "thbase": (0.4, 3.0),
    "thproximal": (1.0, 2.0), "thhub": (0.5, 1.0), "thmiddle": (1.5, 1.0),
    "thdistal": (1.0, 1.0), "metacarpal": (1.0, 1.0), "knuckle": (1.0, 1.0),
    "proximal": (1.0, 1.0),
}
# Middle and distal joints of each finger are driven together through a fixed tendon
# (J0 = J2 + J1): target range, kp, force limit.
_TENDON_GAINS = ((0.0, 3.1415), 0.5, 1.0)
_QZ90: Quat = (1.0, 0.0, 0.0, 1.0)

# body, parent, pos (right hand), quat, mass, ipos, iquat, inertia, joint, kind, axis (right, left)
_PALM_LINKS = (
    ("wrist", None, (0.01, 0, 0.15301), _QZ90, 0.1, (0, 0, 0.029), (0.5, 0.5, 0.5, 0.5),
     (6.4e-05, 4.38e-05, 3.5e-05), "WRJ2", "wrist_y", (_Y, _NY)),
    ("palm", "wrist", (0, 0, 0.034), _ID, 0.3, (0, 0, 0.035), _QZ90,
     (0.0005287, 0.0003581, 0.000191), "WRJ1", "wrist_x", (_X, _X)),
)
_METACARPAL_LINK = (
    "lfmetacarpal", "palm", (-0.033, 0, 0.02071), _ID, 0.03, (0, 0, 0.04), _QZ90,
    (1.638e-05, 1.45e-05, 4.272e-06), "LFJ5", "metacarpal",
    ((0.573576, 0, 0.819152), (0.573576, 0, -0.819152)))
_THUMB_LINKS = (
    ("thbase", "palm", (0.034, -0.00858, 0.029), (0.92388, 0, 0.382683, 0), 0.01, (0, 0, 0),
     _ID, (1.6e-07, 1.6e-07, 1.6e-07), "THJ5", "thbase", (_NZ, _Z)),
    ("thproximal", "thbase", (0, 0, 0), _ID, 0.04, (0, 0, 0.019), _ID,
     (1.36e-05, 1.36e-05, 3.13e-06), "THJ4", "thproximal", (_X, _NX)),
    ("thhub", "thproximal", (0, 0, 0.038), _ID, 0.005, (0, 0, 0), _ID,
     (1e-06, 1e-06, 3e-07), "THJ3", "thhub", (_X, _NX)),
    ("thmiddle", "thhub", (0, 0, 0), _ID, 0.02, (0, 0, 0.016), _ID,
     (5.1e-06, 5.1e-06, 1.21e-06), "THJ2", "thmiddle", (_NY, _NY)),
    ("thdistal", "thmiddle", (0, 0, 0.032), (1, 0, 0, -1), 0.017, (0, 0, 0.0145588), _QZ90,
     (2.37794e-06, 2.27794e-06, 1e-06), "THJ1", "thdistal", (_X, _X)),
)
_LEFT_THBASE_QUAT: Quat = (0.0, -0.382683, 0.0, 0.92388)  # not a mirror of the right one

# Finger: knuckle parent, knuckle pos (right hand), knuckle axis (right, left).
_FINGERS = (
    ("ff", "palm", (0.033, 0, 0.095), (_NY, _Y)),
    ("mf", "palm", (0.011, 0, 0.099), (_NY, _Y)),
    ("rf", "palm", (-0.011, 0, 0.095), (_Y, _NY)),
    ("lf", "lfmetacarpal", (0, 0, 0.06579), (_Y, _NY)),
)
# Finger segments: body, pos, mass, ipos, iquat, inertia, joint, kind.
_SEGMENTS = (
    ("knuckle", None, 0.008, (0, 0, 0), (0.5, 0.5, -0.5, 0.5), (3.2e-07, 2.6e-07, 2.6e-07),
     "J4", "knuckle"),
    ("proximal", (0, 0, 0), 0.03, (0, 0, 0.0225), _QZ90, (1e-05, 9.8e-06, 1.8e-06),
     "J3", "proximal"),
    ("middle", (0, 0, 0.045), 0.017, (0, 0, 0.0125), _QZ90, (2.7e-06, 2.6e-06, 8.7e-07),
     "J2", "middle_distal"),
    ("distal", (0, 0, 0.025), 0.013, (0, 0, 0.0130769), _QZ90,
     (1.28092e-06, 1.12092e-06, 5.3e-07), "J1", "middle_distal"),
)
# Hand actuators in the reference's order; "J0" names a finger's tendon.
_HAND_ACTUATORS = ("WRJ2", "WRJ1", "THJ5", "THJ4", "THJ3", "THJ2", "THJ1",
                   "FFJ4", "FFJ3", "FFJ0", "MFJ4", "MFJ3", "MFJ0", "RFJ4", "RFJ3", "RFJ0",
                   "LFJ5", "LFJ4", "LFJ3", "LFJ0")
_HAND_SOLREF = (0.005, 1.0)
_HAND_SOLIMP = (0.5, 0.99, 0.0001, 0.5, 2.0)

# ----------------------------------------------------------------------------------------
# Shapes: (type, size, where, collides). where is the pos of a sphere/box and the fromto of a
# capsule. H1 shapes are given for the left side (the right side mirrors y), hand shapes for
# the right hand (the left mirrors x). Sizes follow the H1/Shadow link geometry roughly.

_H1_SHAPES = {
    "pelvis": (("capsule", 0.05, (0, -0.1, -0.05, 0, 0.1, -0.05), True),),
    "hip_yaw_link": (("sphere", 0.06, (-0.067, 0, 0), True),),
    "hip_roll_link": (("sphere", 0.05, (0, -0.02, 0), False),),
    "hip_pitch_link": (("capsule", 0.05, (0, 0, -0.03, 0.02, 0, -0.36), True),),
    "knee_link": (("capsule", 0.04, (0, 0, 0, 0.02, 0, -0.33), True),),
    # the sole: two rails 5 cm apart from heel to toe, bottom 7 cm below the ankle axis
    "ankle_link": (("capsule", 0.014, (-0.035, 0.025, -0.056, 0.14, 0.025, -0.056), True),
                   ("capsule", 0.014, (-0.035, -0.025, -0.056, 0.14, -0.025, -0.056), True)),
    "torso_link": (("box", (0.07, 0.1, 0.22), (0, 0, 0.25), True),
                   ("sphere", 0.073, (0.045, 0, 0.68), True),
                   ("capsule", 0.04, (0.02, 0, 0.47, 0.03, 0, 0.6), False)),  # neck
    "shoulder_pitch_link": (("sphere", 0.045, (0, 0.05, -0.01), False),),
    "shoulder_roll_link": (("capsule", 0.04, (0, 0.01, 0.008, 0, -0.07, -0.02), False),),
    "shoulder_yaw_link": (("capsule", 0.03, (0, 0, 0.15, 0, 0, -0.2), True),),
    "elbow_link": (("capsule", 0.025, (0, 0, 0, 0.28, 0, -0.015), True),
                   ("sphere", 0.033, (0.28, 0, -0.015), True)),
}
_HAND_SHAPES = {
    "mount": ("capsule", 0.025, (0, 0, 0.01, 0.01, 0, 0.13)),  # the forearm up to the wrist
    "wrist": ("capsule", 0.011, (-0.026, 0, 0.034, 0.031, 0, 0.034)),
    "palm": ("box", (0.031, 0.012, 0.049), (0.011, 0, 0.038)),
    "lfmetacarpal": ("box", (0.011, 0.012, 0.025), (0.002, 0, 0.033)),
    "thbase": ("sphere", 0.013, (0, 0, 0)),
    "thproximal": ("capsule", 0.0105, (0, 0, 0.011, 0, 0, 0.029)),
    "thhub": ("sphere", 0.011, (0, 0, 0)),
    "thmiddle": ("capsule", 0.009, (0, 0, 0.003, 0, 0, 0.03)),
    "thdistal": ("capsule", 0.009, (0, 0, 0.002, 0, 0, 0.025)),
    "knuckle": ("sphere", 0.009, (0, 0, 0)),
    "proximal": ("capsule", 0.009, (0, 0, 0.005, 0, 0, 0.045)),
    "middle": ("capsule", 0.009, (0, 0, 0, 0, 0, 0.025)),
    "distal": ("capsule", 0.008, (0, 0, 0.002, 0, 0, 0.022)),
}

# Sites: body, name, pos (reference order: by body, then as declared).
_SITES = (
    ("pelvis", "com", (0, 0, 0)),
    ("left_ankle_link", "left_foot", (0, 0, -0.05)),
    ("right_ankle_link", "right_foot", (0, 0, -0.05)),
    ("torso_link", "left_eye", (0.1, 0.03, 0.65)),
    ("torso_link", "right_eye", (0.1, -0.03, 0.65)),
    ("torso_link", "head", (0, 0, 0.7)),
    ("torso_link", "imu", (-0.04452, -0.01891, 0.27756)),
    ("left_elbow_link", "left_hand", (0.31, 0, -0.01)),
    ("right_elbow_link", "right_hand", (0.31, 0, -0.01)),
)
_EYE_QUAT: Quat = (1.0, 0.0, 1.0, 0.0)  # site z axis along the torso's x (looking forward)

_GEOM_TYPES = {"sphere": mujoco.mjtGeom.mjGEOM_SPHERE, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
               "box": mujoco.mjtGeom.mjGEOM_BOX}
_VISUAL_RGBA = (0.15, 0.15, 0.17, 1.0)
_HAND_RGBA = (0.3, 0.3, 0.32, 1.0)
_COLLISION_RGBA = (0.8, 0.3, 0.3, 0.5)
_VISUAL_GROUP, _COLLISION_GROUP = 2, 3


def _check(robot: str) -> None:
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; valid robots: {', '.join(ROBOTS)}")


def _mirror(v: Sequence[float], axis: int) -> tuple[float, ...]:
    """Negate coordinate ``axis`` of a point (3) or a segment (6)."""
    return tuple(-x if i % 3 == axis else x for i, x in enumerate(v))


def _finger_rows(finger: str, parent: str, knuckle_pos: Vec, knuckle_axes) -> list[tuple]:
    """Rows (as in _PALM_LINKS) of one finger's four segments, knuckle first."""
    rows, prev = [], parent
    for seg, pos, mass, ipos, iquat, inertia, joint, kind in _SEGMENTS:
        axes = knuckle_axes if seg == "knuckle" else (_X, _X)
        rows.append((finger + seg, prev, knuckle_pos if pos is None else pos, _ID, mass, ipos,
                     iquat, inertia, finger.upper() + joint, kind, axes))
        prev = finger + seg
    return rows


def _hand_links(side: str) -> list[tuple[_Link, str, str]]:
    """One hand's links ("lh" or "rh") in the reference's tree order: (link, shape, joint kind)."""
    left = side == "lh"
    rows = list(_PALM_LINKS)
    for finger, parent, knuckle_pos, axes in _FINGERS[:3]:
        rows += _finger_rows(finger, parent, knuckle_pos, axes)
    rows += [_METACARPAL_LINK, *_finger_rows(*_FINGERS[3]), *_THUMB_LINKS]
    mount = "left_hand" if left else "right_hand"
    links = []
    for body, parent, pos, quat, mass, ipos, iquat, inertia, joint, kind, axes in rows:
        if left and body != "wrist":  # the wrist sits at the same forearm offset on both sides
            pos = _mirror(pos, 0)
        if left and body == "thbase":
            quat = _LEFT_THBASE_QUAT
        rng, damping = _HAND_JOINTS[kind]
        link = _Link(f"{side}_{body}", f"{side}_{parent}" if parent else mount, pos, quat, mass,
                     ipos, iquat, inertia, f"{side}_{joint}", axes[1] if left else axes[0], rng,
                     damping, _HAND_ARMATURE, _HAND_FRICTIONLOSS)
        shape = body if body in _HAND_SHAPES else body[2:]  # "ffmiddle" -> "middle"
        links.append((link, shape, kind))
    return links


def _add_shape(body: mujoco.MjsBody, shape, *, collides: bool, rgba, hand: bool = False) -> None:
    """A visual copy of ``shape`` and, if it ``collides``, a massless collision copy."""
    kind, size, where = shape
    size = (size, 0.0, 0.0) if np.isscalar(size) else size
    variants = [(0, 0, _VISUAL_GROUP, rgba)]
    if collides:
        variants.append((1, 0, _COLLISION_GROUP, _COLLISION_RGBA))
    for contype, conaffinity, group, color in variants:
        geom = body.add_geom(type=_GEOM_TYPES[kind], size=size, contype=contype,
                             conaffinity=conaffinity, group=group, rgba=color, mass=0.0,
                             density=0.0, margin=0.0, gap=0.0)
        if kind == "capsule":
            geom.fromto = where
        else:
            geom.pos = where
        if hand and contype:
            geom.solref, geom.solimp = _HAND_SOLREF, _HAND_SOLIMP


def _add_link(spec: mujoco.MjSpec, bodies: dict, link: _Link) -> mujoco.MjsBody:
    parent = spec.worldbody if link.parent is None else bodies[link.parent]
    body = parent.add_body(name=link.name, pos=link.pos, quat=link.quat, explicitinertial=True,
                           mass=link.mass, ipos=link.ipos, iquat=link.iquat,
                           inertia=link.inertia)
    if link.parent is None:
        body.add_freejoint(name="free_base")
    elif link.joint is not None:
        body.add_joint(name=link.joint, type=mujoco.mjtJoint.mjJNT_HINGE, axis=link.axis,
                       range=link.range, limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                       damping=(link.damping, 0.0, 0.0), armature=link.armature,
                       frictionloss=link.frictionloss)
    bodies[link.name] = body
    return body


def _add_position(spec: mujoco.MjSpec, name: str, target: str, ctrlrange, kp: float, kv: float,
                  force: float, *, tendon: bool = False) -> None:
    """A position servo: force = kp (ctrl - q) - kv qdot, clamped to +-force."""
    trn = mujoco.mjtTrn.mjTRN_TENDON if tendon else mujoco.mjtTrn.mjTRN_JOINT
    act = spec.add_actuator(name=name, target=target, trntype=trn, ctrlrange=ctrlrange,
                            ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
                            forcerange=(-force, force),
                            forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE)
    act.set_to_position(kp=kp, kv=kv)


def add_robot(spec: mujoco.MjSpec, robot: str, *, hand_collisions: bool = False) -> None:
    """Add the robot to ``spec.worldbody``: root body ``pelvis`` with the free joint ``free_base``.

    Adds bodies, joints, geoms, sites, the hands' tendons and the position actuators (body
    joints first, then the left and the right hand's). Angles are radians: this sets
    ``spec.compiler.degree = False``.

    Args:
        spec: the spec to add to; call before adding other actuated things so that the
            robot's joints and actuators come first (qpos[:nq], ctrl[:nu] of :func:`robot_size`).
        robot: "h1hand" or "h1".
        hand_collisions: give each hand link a collision primitive (h1hand only; MJX is
            much slower with them). Off: the hands have visual geoms only.

    Raises:
        ValueError: for an unknown robot name.
    """
    _check(robot)
    spec.compiler.degree = False
    bodies: dict[str, mujoco.MjsBody] = {}
    body_joints = []
    for link in _H1_LINKS:
        body = _add_link(spec, bodies, link)
        side = 1 if link.name.startswith("right_") else 0
        key = link.name.removeprefix("left_").removeprefix("right_")
        for kind, size, where, collides in _H1_SHAPES[key]:
            _add_shape(body, (kind, size, _mirror(where, 1) if side else where),
                       collides=collides, rgba=_VISUAL_RGBA)
        if link.joint:
            body_joints.append((link.joint, link.range))
        if link.name.endswith("elbow_link"):
            hand_joint = _add_hand(spec, bodies, robot, link.name.split("_")[0], hand_collisions)
            if hand_joint:
                body_joints.append(hand_joint)

    for body, name, pos in _SITES:
        quat = _EYE_QUAT if name.endswith("_eye") else _ID
        bodies[body].add_site(name=name, pos=pos, quat=quat, size=(0.01, 0, 0), group=4)

    for joint, rng in body_joints:
        kp, kv, force = _H1_GAINS[_H1_CLASS[joint.removeprefix("left_").removeprefix("right_")]]
        _add_position(spec, joint, joint, rng, kp, kv, force)
    if robot == "h1hand":
        _add_hand_actuators(spec)


def _add_hand(spec, bodies, robot, side_word, hand_collisions):
    """The marker body (h1) or the wrist-yaw mount and the hand (h1hand) on one forearm.

    Returns the wrist-yaw joint (name, range) for h1hand, else None.
    """
    elbow = bodies[f"{side_word}_elbow_link"]
    name = f"{side_word}_hand"
    if robot == "h1":  # an empty frame, as in the reference
        bodies[name] = elbow.add_body(name=name, pos=_MARKER_POS)
        return None
    left = side_word == "left"
    rng = (-0.15, 1.57)
    mount = _Link(name, elbow.name, _HAND_MOUNT_POS, _HAND_MOUNT_QUAT, 0.001, (0, 0, 0.001), _ID,
                  (1e-05, 1e-05, 1e-05), f"{side_word}_wrist_yaw", _Z if left else _NZ, rng)
    links = [(mount, "mount", None), *_hand_links("lh" if left else "rh")]
    for link, shape_key, _ in links:
        body = _add_link(spec, bodies, link)
        kind, size, where = _HAND_SHAPES[shape_key]
        _add_shape(body, (kind, size, _mirror(where, 0) if left else where),
                   collides=hand_collisions, rgba=_HAND_RGBA, hand=True)
    return mount.joint, rng


def _add_hand_actuators(spec: mujoco.MjSpec) -> None:
    """Finger tendons (J0 = J2 + J1) and the 2 x 20 hand actuators, left hand first."""
    kinds = {}
    for side in ("lh", "rh"):
        kinds.update({link.joint: (link.range, kind) for link, _, kind in _hand_links(side)})
        for finger in ("FF", "MF", "RF", "LF"):
            tendon = spec.add_tendon(name=f"{side}_{finger}J0")
            tendon.wrap_joint(f"{side}_{finger}J2", 1.0)
            tendon.wrap_joint(f"{side}_{finger}J1", 1.0)
    for side in ("lh", "rh"):
        for joint in _HAND_ACTUATORS:
            target, name = f"{side}_{joint}", f"{side}_A_{joint}"
            if joint.endswith("J0"):
                ctrlrange, kp, force = _TENDON_GAINS
                _add_position(spec, name, target, ctrlrange, kp, 0.0, force, tendon=True)
            else:
                rng, kind = kinds[target]
                kp, force = _HAND_GAINS[kind]
                _add_position(spec, name, target, rng, kp, 0.0, force)


def robot_spec(robot: str, *, hand_collisions: bool = False) -> mujoco.MjSpec:
    """A fresh spec: MJX-friendly options, a floor plane ``floor``, a light and the robot.

    Options: timestep 2 ms, Newton solver with :data:`ITERATIONS` / :data:`LS_ITERATIONS`,
    dense Jacobian, eulerdamp on. The floor (size 20 x 20, infinite for collisions) is
    contype 0 / conaffinity 1 like every static scene geom.

    Args:
        robot: "h1hand" or "h1".
        hand_collisions: see :func:`add_robot`.

    Returns:
        The spec, not compiled; tasks add their scene to it.
    """
    _check(robot)
    spec = mujoco.MjSpec()
    spec.modelname = robot
    opt = spec.option
    opt.timestep = TIMESTEP
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    opt.iterations = ITERATIONS
    opt.ls_iterations = LS_ITERATIONS
    opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
    spec.worldbody.add_light(pos=(0, 0, 10), dir=(0, 0, -1),
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, ambient=(0.1, 0.1, 0.1),
                             diffuse=(0.5, 0.5, 0.5), specular=(0.3, 0.3, 0.3))
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=(20, 20, 1),
                            contype=0, conaffinity=1, rgba=(0.9, 0.9, 0.9, 1))
    add_robot(spec, robot, hand_collisions=hand_collisions)
    return spec


def robot_size(robot: str) -> tuple[int, int, int]:
    """(nq, nv, nu) of the robot alone: (76, 75, 61) for h1hand, (26, 25, 19) for h1."""
    _check(robot)
    body = sum(link.joint is not None for link in _H1_LINKS)  # 19 hinges, one actuator each
    if robot == "h1":
        return 7 + body, 6 + body, body
    hinges = body + 2 * (1 + len(_hand_links("rh")))  # + wrist yaw and 24 hand joints per side
    return 7 + hinges, 6 + hinges, body + 2 + 2 * len(_HAND_ACTUATORS)


def standing_qpos(robot: str) -> np.ndarray:
    """The walk task's keyframe of the robot alone.

    Root at (0, 0, 0.98) with identity orientation; hip pitch -0.4, knee 0.8, ankle -0.4 on
    both legs; every other joint 0.

    Returns:
        float64[nq]: nq = 76 for h1hand, 26 for h1.
    """
    nq = robot_size(robot)[0]
    qpos = np.zeros(nq)
    qpos[2], qpos[3] = 0.98, 1.0
    for first in (7 + 2, 7 + 7):  # left then right leg: hip yaw, roll, pitch, knee, ankle
        qpos[first:first + 3] = (-0.4, 0.8, -0.4)
    return qpos
