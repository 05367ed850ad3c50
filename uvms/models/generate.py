"""Writes the robot and scene models (SDF, OBJ meshes, hydrodynamics YAML) from one source.

Every number of every model is in this file, next to where it comes from; the README of
each model folder explains them. Run ``python -m uvms.models.generate`` after changing a
number; ``tests/uvms/test_models.py`` fails when the committed files differ from what this
writes, so files and derivation cannot drift apart.

Body frames are x forward, y left, z up (FLU); marine data in FRD is converted with
``uvms.frames``. Mass and hydrodynamic parameters come from ``uvms.hull.derive``.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import yaml
from pydrake.math import RollPitchYaw, RotationMatrix

from uvms.frames import p_flu_from_frd
from uvms.hull import SEA_WATER_DENSITY, BodyParameters, Cylinder, Sphere, derive

HERE = Path(__file__).parent
RHO = SEA_WATER_DENSITY

# --------------------------------------------------------------------------------------
# SDF helpers


def _f(x) -> str:
    return " ".join(f"{v:.9g}" for v in np.atleast_1d(x))


def _rpy_z_to(axis) -> np.ndarray:
    """Roll-pitch-yaw of a frame whose z axis is ``axis`` (SDF cylinders are along z)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, a)
    s, c = np.linalg.norm(v), z @ a
    if s < 1e-12:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
        ang = math.atan2(s, c)
        R = np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K
    return RollPitchYaw(RotationMatrix(R)).vector()


def _pose(xyz=(0, 0, 0), rpy=(0, 0, 0), relative_to: str | None = None) -> str:
    rel = f' relative_to="{relative_to}"' if relative_to else ""
    return f"<pose{rel}>{_f(xyz)} {_f(rpy)}</pose>"


def _shape_xml(part, color) -> tuple[str, str]:
    if isinstance(part, Cylinder):
        pose = _pose(part.center, _rpy_z_to(part.axis))
        geom = f"<cylinder><radius>{part.radius:.6g}</radius><length>{part.length:.6g}</length></cylinder>"
    else:
        pose = _pose(part.center)
        geom = f"<sphere><radius>{part.radius:.6g}</radius></sphere>"
    return pose, geom


def _geometry(name, parts, color, collide=True) -> str:
    out = []
    for i, p in enumerate(parts):
        pose, geom = _shape_xml(p, color)
        out.append(
            f'<visual name="{name}_v{i}">{pose}<geometry>{geom}</geometry>'
            f"<material><diffuse>{_f(color)}</diffuse></material></visual>"
        )
        if collide:
            out.append(
                f'<collision name="{name}_c{i}">{pose}<geometry>{geom}</geometry></collision>'
            )
    return "\n      ".join(out)


def _inertial(params: BodyParameters) -> str:
    I = params.inertia
    return (
        f"<inertial>{_pose(params.center_of_gravity)}<mass>{params.mass:.6g}</mass><inertia>"
        f"<ixx>{I[0, 0]:.6g}</ixx><ixy>{I[0, 1]:.6g}</ixy><ixz>{I[0, 2]:.6g}</ixz>"
        f"<iyy>{I[1, 1]:.6g}</iyy><iyz>{I[1, 2]:.6g}</iyz><izz>{I[2, 2]:.6g}</izz>"
        "</inertia></inertial>"
    )


def _link(
    name, parts, color, pose="", extra="", collide=True, params=None
) -> tuple[str, BodyParameters]:
    params = params or derive(parts, rho=RHO)
    xml = (
        f'<link name="{name}">{pose}\n      {_inertial(params)}\n      '
        f"{_geometry(name, parts, color, collide)}\n      {extra}</link>"
    )
    return xml, params


def _joint(
    name,
    kind,
    parent,
    child,
    axis,
    xyz=(0, 0, 0),
    lower=None,
    upper=None,
    effort=100.0,
    velocity=1.0,
    rpy=(0, 0, 0),
):
    """A joint at pose (xyz, rpy) in its PARENT link (URDF's convention); ``_sdf`` then
    places the child link at the joint. (SDFormat's default would read a joint's pose in
    its child, with every link at the model origin: a collapsed chain.)"""
    pose = _pose(xyz, rpy, relative_to=parent)
    limit = ""
    if lower is not None:
        limit = f"<lower>{lower:.6g}</lower><upper>{upper:.6g}</upper>"
    return (
        f'<joint name="{name}" type="{kind}"><parent>{parent}</parent><child>{child}</child>{pose}'
        f"<axis><xyz>{_f(axis)}</xyz><limit>{limit}<effort>{effort:.6g}</effort>"
        f"<velocity>{velocity:.6g}</velocity></limit></axis></joint>"
    )


_JOINT_RE = re.compile(r'<joint name="(\w+)" type="\w+"><parent>\w+</parent><child>(\w+)</child>')


def _place_children(body: str) -> str:
    """Give every joint's child link the pose of its joint (``<pose relative_to=joint>``)."""
    for joint, child in _JOINT_RE.findall(body):
        tag = f'<link name="{child}">'
        if tag not in body:
            raise ValueError(f"joint {joint}: no link {child}")
        body = body.replace(tag, f'{tag}<pose relative_to="{joint}"/>', 1)
    return body


# The end-effector's calibration marker (paper sec. 4.2; scanner/calibration/marker.py): a
# 60 mm plate (45 mm ArUco square), facing the link's +x, its frame's z out of the face. It
# stands 12 mm or more off the link's surface so that a few mm of mounting error (the
# calibration's unknown) cannot sink it into the link.
MARKER_PLATE = 0.06


def _marker_visual(xyz) -> str:
    return (
        f'<visual name="marker">{_pose(xyz, (0, math.pi / 2, 0))}'
        f"<geometry><box><size>{_f((MARKER_PLATE, MARKER_PLATE, 0.002))}</size></box></geometry>"
        "<material><diffuse>0.1 0.1 0.1 1</diffuse></material></visual>"
    )


def _marker_frame(link, xyz) -> str:
    return f'<frame name="marker" attached_to="{link}">{_pose(xyz, (0, math.pi / 2, 0))}</frame>'


def _sdf(model, body, static=False) -> str:
    body = _place_children(body)
    st = "<static>true</static>" if static else ""
    return (
        '<?xml version="1.0"?>\n<!-- Generated by uvms/models/generate.py; edit that file. -->\n'
        f'<sdf version="1.9">\n<model name="{model}">{st}\n  {body}\n</model>\n</sdf>\n'
    )


def _write_yaml(path: Path, header: str, bodies: dict[str, BodyParameters], extra=None):
    data = {"water_density": RHO, "bodies": {k: v.to_dict() for k, v in bodies.items()}}
    if extra:
        data.update(extra)
    body = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)
    text = "# " + header.replace("\n", "\n# ") + "\n" + body
    path.write_text(text)


# --------------------------------------------------------------------------------------
# Girona 500 (Ribas et al., "Girona 500 AUV: from survey to intervention", IEEE/ASME
# Trans. Mechatronics 17(1), 2012; paper sec. 3.3.1): 1.5 x 1.0 x 1.0 m, under 200 kg,
# two upper buoyant hulls, one heavy lower hull, 5 thrusters.

G500_THRUSTERS_FRD = {  # name: (position in FRD, m; thrust axis in FRD)
    "SurgePort": ((-0.3297, -0.2587, -0.021), (1, 0, 0)),
    "SurgeStarboard": ((-0.3297, 0.2587, -0.021), (1, 0, 0)),
    "HeaveBow": ((0.5347, 0.0, -0.3137), (0, 0, 1)),
    "HeaveStern": ((-0.5827, 0.0, -0.3137), (0, 0, 1)),
    "Sway": ((-0.0627, 0.0307, -0.021), (0, 1, 0)),
}
G500_UPPER_Y, G500_UPPER_Z, G500_UPPER_R = 0.29, 0.30, 0.10
G500_LOWER_Z, G500_LOWER_R = -0.32, 0.11
G500_HULL_LENGTH, G500_LOWER_LENGTH = 1.40, 1.50
G500_NET_BUOYANCY = 0.01  # 1 % positive, the usual AUV trim (surfaces on failure)


def girona500_parts() -> list:
    """The hulls, frame struts and thruster housings; the vehicle with its scanner is
    trimmed to 1 % positive buoyancy by the lower hull's ballast."""
    upper = [
        Cylinder(
            G500_UPPER_R,
            G500_HULL_LENGTH,
            (0.0, s * G500_UPPER_Y, G500_UPPER_Z),
            (1, 0, 0),
            20.0,
            0.3,
        )
        for s in (1, -1)
    ]
    struts = [
        Cylinder(0.03, 0.62, (x, s * 0.2, 0.0), (0, 0, 1), 6.0, 1.0)
        for x in (0.45, -0.45)
        for s in (1, -1)
    ]
    thrusters = []
    for p_frd, d_frd in G500_THRUSTERS_FRD.values():
        thrusters.append(
            Cylinder(0.05, 0.2, tuple(p_flu_from_frd(p_frd)), tuple(np.abs(d_frd)), 3.0, 1.0)
        )
    others = upper + struts + thrusters
    v_lower = math.pi * G500_LOWER_R**2 * G500_LOWER_LENGTH
    volume = sum(p.volume for p in others) + v_lower
    # The lower hull's ballast trims the vehicle with its scanner to the net buoyancy.
    scanner = scanner_parts()
    volume += sum(p.volume for p in scanner)
    m_lower = RHO * volume / (1 + G500_NET_BUOYANCY) - sum(p.mass for p in others + scanner)
    lower = Cylinder(
        G500_LOWER_R, G500_LOWER_LENGTH, (0.0, 0.0, G500_LOWER_Z), (1, 0, 0), m_lower, 0.3
    )
    return [lower, *upper, *struts, *thrusters]


def girona500_thruster_frames() -> str:
    frames = []
    for name, (p_frd, d_frd) in G500_THRUSTERS_FRD.items():
        p = p_flu_from_frd(p_frd)
        d = p_flu_from_frd(d_frd)
        # Frame x axis along d: yaw/pitch of x onto d.
        yaw = math.atan2(d[1], d[0])
        pitch = -math.asin(max(-1.0, min(1.0, d[2])))
        frames.append(
            f'<frame name="thruster_{name}" attached_to="base_link">{_pose(p, (0, pitch, yaw))}</frame>'
        )
    return "\n  ".join(frames)


# Payload-area mounts on the Girona 500 (our choice, front of the lower hull, as in Fig. 5).
G500_ARM_MOUNT = ((0.55, 0.0, -0.45), (math.pi, 0.0, 0.0))  # arm base z points down
# The scanner looks forward, 34 deg down and 17 deg in towards the arm from the port side:
# right above the arm (y = -0.15, pitch 0.7), the upper arm hid the wrist and its marker in
# every random arm pose tried (sec. 4.2); from here 30 of 1797 random poses show the whole
# marker, unhidden, within 55 deg of facing the camera (arm dataset of seed 2,
# scanner/calibration/arm_dataset.py; tests/uvms/test_models.py checks that some do).
G500_SCANNER_MOUNT = ((0.45, 0.25, -0.30), (0.0, 0.6, -0.3))
# Foam added with the arm, as done on the real vehicle: cancels the arm's 12 kg wet weight.
TRIM_FOAM_DENSITY = 350.0  # kg/m^3, syntactic foam rated to 500 m


TRIM_FOAM_XYZ = (0.77, -0.06, 0.46)  # m in the base frame, on top of the frame's front


def trim_foam_parts(wet_weight_kg: float) -> list:
    volume = wet_weight_kg / (RHO - TRIM_FOAM_DENSITY)
    length = 0.6
    r = math.sqrt(volume / (math.pi * length))
    # Placed where its lift cancels the arm's wet weight moment at the working pose
    # (arm_start_rad of sims/grasp_scenario.py: the arm reaching forward and down): 0.77 m forward,
    # 6 cm to starboard; a 12 kg moment error at 0.77 m would pitch the vehicle 16 deg.
    return [Cylinder(r, length, TRIM_FOAM_XYZ, (1, 0, 0), TRIM_FOAM_DENSITY * volume, 0.3)]


# --------------------------------------------------------------------------------------
# ECA/CSIP Light-Weight ARM 5E (paper sec. 3.3.2): 4 revolute joints + 1-DoF gripper,
# 1 m reach, 29 kg in air, 12 kg in water. Kinematics: the 5E Micro's public layout,
# scaled so that the reach (j1 to jaw tip, fully stretched) is 1 m.

MICRO = {"l1": 0.1065, "l2": 0.23332, "l3": (0.103, 0.0, 0.201), "grip": 0.12}
MICRO_REACH = MICRO["l1"] + MICRO["l2"] + math.hypot(MICRO["l3"][0], MICRO["l3"][2]) + MICRO["grip"]
ECA_SCALE = 1.0 / MICRO_REACH
ECA_MASS_AIR, ECA_MASS_WET = 29.0, 12.0
ECA_LIMITS = {
    "j1": (-0.43, 1.54),
    "j2": (-0.10, 1.45),
    "j3": (-1.22, 0.645),
    "j4": (-math.pi, math.pi),
}
ECA_VELOCITY = 0.6  # rad/s, assumed (no public figure; a typical electric-arm joint speed)
ECA_EFFORT = {"j1": 150.0, "j2": 150.0, "j3": 100.0, "j4": 30.0, "jaw": 20.0}  # N m


def _eca_marker_xyz(dims):
    """On the wrist (link4), 70 mm off its axis (its radius is 57 mm)."""
    return (0.07, 0.0, dims["grip"] * 0.2)


def eca5e_geometry():
    s = ECA_SCALE
    l1, l2, grip = MICRO["l1"] * s, MICRO["l2"] * s, MICRO["grip"] * s
    l3 = np.array(MICRO["l3"]) * s
    l3_len = float(np.linalg.norm(l3))
    # Link shapes (radius scaled later so the total displaced volume is 17 L).
    shapes = {
        "base_link": [(0.08, 0.12, (0, 0, 0.06), (0, 0, 1))],
        "link1": [(0.07, l1, (l1 / 2, 0, 0), (1, 0, 0))],
        "link2": [(0.06, l2, (l2 / 2, 0, 0), (1, 0, 0))],
        "link3": [(0.055, l3_len, tuple(l3 / 2), tuple(l3 / l3_len))],
        "link4": [
            (0.05, grip * 0.5, (0, 0, grip * 0.25), (0, 0, 1)),
            (0.015, grip * 0.5, (-0.03, 0, grip * 0.75), (0, 0, 1)),
        ],
        "jaw_link": [(0.015, grip * 0.5, (0, 0, grip * 0.25), (0, 0, 1))],
    }
    raw_volume = sum(math.pi * r**2 * L for parts in shapes.values() for r, L, _, _ in parts)
    k = math.sqrt((ECA_MASS_AIR - ECA_MASS_WET) / RHO / raw_volume)
    density = ECA_MASS_AIR / (raw_volume * k**2)
    links = {
        name: [
            Cylinder(r * k, L, c, a, density * math.pi * (r * k) ** 2 * L, 0.8)
            for r, L, c, a in parts
        ]
        for name, parts in shapes.items()
    }
    return links, {"l1": l1, "l2": l2, "l3": l3, "grip": grip}


def write_eca5e(folder: Path) -> dict[str, BodyParameters]:
    links, dims = eca5e_geometry()
    color = (0.85, 0.85, 0.8, 1)
    xml, params = [], {}
    for name, parts in links.items():
        extra = ""
        if name == "link4":
            extra = _marker_visual(_eca_marker_xyz(dims))
        x, p = _link(name, parts, color, extra=extra)
        xml.append(x)
        params[name] = p
    l3 = dims["l3"]
    xml += [
        _joint(
            "j1",
            "revolute",
            "base_link",
            "link1",
            (0, 0, 1),
            (0, 0, 0.12),
            *ECA_LIMITS["j1"],
            ECA_EFFORT["j1"],
            ECA_VELOCITY,
        ),
        _joint(
            "j2",
            "revolute",
            "link1",
            "link2",
            (0, 1, 0),
            (dims["l1"], 0, 0),
            *ECA_LIMITS["j2"],
            ECA_EFFORT["j2"],
            ECA_VELOCITY,
        ),
        _joint(
            "j3",
            "revolute",
            "link2",
            "link3",
            (0, 1, 0),
            (dims["l2"], 0, 0),
            *ECA_LIMITS["j3"],
            ECA_EFFORT["j3"],
            ECA_VELOCITY,
        ),
        _joint(
            "j4",
            "revolute",
            "link3",
            "link4",
            (0, 0, 1),
            tuple(l3),
            *ECA_LIMITS["j4"],
            ECA_EFFORT["j4"],
            ECA_VELOCITY,
        ),
        _joint(
            "jaw",
            "revolute",
            "link4",
            "jaw_link",
            (0, 1, 0),
            (0.03, 0, dims["grip"] * 0.5),
            0.0,
            0.6,
            ECA_EFFORT["jaw"],
            ECA_VELOCITY,
        ),
    ]
    # link4's frames: the end-effector (grasp point between the jaws) and the marker.
    xml.append(
        f'<frame name="end_effector" attached_to="link4">{_pose((0, 0, dims["grip"]))}</frame>'
    )
    xml.append(_marker_frame("link4", _eca_marker_xyz(dims)))
    (folder / "eca5e.sdf").write_text(_sdf("eca5e", "\n  ".join(xml)))
    return params


# --------------------------------------------------------------------------------------
# Fixed-base system of sec. 3.2: Cartesian gantry (X 3.85 m, Y 2.77 m travel; Z unused)
# with an Adroit-like 6-DoF arm (about 1 m, 10 kg in air) and a pan-tilt for the scanner.

GANTRY_X, GANTRY_Y = 3.85, 2.77
GANTRY_HEAD_Z = -0.3  # m, the head's height in the tank frame (water surface at z = 0)
ADROIT_MASS = 10.0
ADROIT_LINKS = [  # name, joint axis (in parent), joint offset from parent (m), shapes
    ("shoulder", (0, 0, 1), (0, 0, -0.08), [(0.05, 0.10, (0, 0, -0.05), (0, 0, 1))]),
    ("upper_arm", (0, 1, 0), (0, 0, -0.10), [(0.045, 0.40, (0, 0, -0.20), (0, 0, 1))]),
    ("forearm", (0, 1, 0), (0, 0, -0.40), [(0.04, 0.35, (0, 0, -0.175), (0, 0, 1))]),
    ("wrist1", (0, 0, 1), (0, 0, -0.35), [(0.035, 0.06, (0, 0, -0.03), (0, 0, 1))]),
    ("wrist2", (0, 1, 0), (0, 0, -0.06), [(0.035, 0.06, (0, 0, -0.03), (0, 0, 1))]),
    (
        "hand",
        (0, 0, 1),
        (0, 0, -0.06),
        [(0.045, 0.05, (0, 0, -0.025), (0, 0, 1))]
        + [
            (0.012, 0.09, (0.03 * math.cos(a), 0.03 * math.sin(a), -0.095), (0, 0, 1))
            for a in (0, 2.09, 4.19)
        ],
    ),
]
ADROIT_LIMIT, ADROIT_VELOCITY, ADROIT_EFFORT = 2.9, 1.0, 60.0
ADROIT_MARKER_XYZ = (0.06, 0.0, -0.03)  # on the hand, 60 mm off its axis (radius 45 mm)


def write_gantry_arm(folder: Path) -> dict[str, BodyParameters]:
    xml, params = [], {}
    steel = (0.5, 0.5, 0.55, 1)
    box = lambda n, size, xyz, color: (  # noqa: E731
        f'<visual name="{n}">{_pose(xyz)}<geometry><box><size>{_f(size)}</size></box></geometry>'
        f"<material><diffuse>{_f(color)}</diffuse></material></visual>"
    )
    inert = lambda m, s: (  # noqa: E731
        f"<inertial><mass>{m}</mass><inertia><ixx>{s}</ixx><iyy>{s}</iyy><izz>{s}</izz>"
        "<ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia></inertial>"
    )
    xml.append(
        f'<link name="gantry_base">{inert(100, 50)}{box("rail", (GANTRY_X + 0.4, 0.1, 0.1), (GANTRY_X / 2, 0, 0.5), steel)}</link>'
    )
    xml.append(
        f'<link name="x_carriage">{inert(40, 10)}{box("bridge", (0.15, GANTRY_Y + 0.4, 0.12), (0, GANTRY_Y / 2, 0.5), steel)}</link>'
    )
    xml.append(
        f'<link name="head">{inert(20, 2)}{box("column", (0.12, 0.12, 0.8), (0, 0, 0.1), steel)}</link>'
    )
    xml.append(
        _joint(
            "gantry_x",
            "prismatic",
            "gantry_base",
            "x_carriage",
            (1, 0, 0),
            (0, 0, 0),
            0.0,
            GANTRY_X,
            2000,
            0.5,
        )
    )
    xml.append(
        _joint(
            "gantry_y",
            "prismatic",
            "x_carriage",
            "head",
            (0, 1, 0),
            (0, 0, 0),
            0.0,
            GANTRY_Y,
            2000,
            0.5,
        )
    )
    # Adroit-like arm hanging from the head, masses so that the arm totals 10 kg in air.
    raw = sum(math.pi * r**2 * L for _, _, _, shapes in ADROIT_LINKS for r, L, _, _ in shapes)
    density = ADROIT_MASS / raw
    parent, offset_z = "head", GANTRY_HEAD_Z - 0.3
    color = (0.2, 0.2, 0.22, 1)
    for i, (name, axis, offset, shapes) in enumerate(ADROIT_LINKS):
        parts = [Cylinder(r, L, c, a, density * math.pi * r**2 * L, 0.8) for r, L, c, a in shapes]
        extra = ""
        if name == "hand":
            extra = _marker_visual(ADROIT_MARKER_XYZ)
        x, p = _link(name, parts, color, extra=extra)
        xml.append(x)
        params[name] = p
        pose = (0.15, 0, offset_z) if i == 0 else offset
        xml.append(
            _joint(
                f"arm_j{i + 1}",
                "revolute",
                parent,
                name,
                axis,
                pose,
                -ADROIT_LIMIT,
                ADROIT_LIMIT,
                ADROIT_EFFORT,
                ADROIT_VELOCITY,
            )
        )
        parent = name
    xml.append(f'<frame name="end_effector" attached_to="hand">{_pose((0, 0, -0.14))}</frame>')
    xml.append(_marker_frame("hand", ADROIT_MARKER_XYZ))
    # Pan-tilt with the scanner, on the head beside the arm.
    pan = [Cylinder(0.04, 0.08, (0, 0, -0.04), (0, 0, 1), 1.0, 0.8)]
    scanner = scanner_parts()
    for name, parts in (("pan", pan), ("scanner", scanner)):
        x, p = _link(name, parts, (0.9, 0.6, 0.1, 1))
        xml.append(x)
        params[name] = p
    xml.append(
        _joint(
            "pan_joint",
            "revolute",
            "head",
            "pan",
            (0, 0, 1),
            (-0.15, 0, GANTRY_HEAD_Z - 0.3),
            -math.pi,
            math.pi,
            20,
            1.0,
        )
    )
    xml.append(
        _joint(
            "tilt_joint",
            "revolute",
            "pan",
            "scanner",
            (0, 1, 0),
            (0, 0, -0.12),
            -1.6,
            1.6,
            20,
            1.0,
        )
    )
    xml.append(scanner_frame("scanner"))
    (folder / "gantry_arm.sdf").write_text(_sdf("gantry_arm", "\n  ".join(xml)))
    return params


def scanner_parts() -> list:
    """The scanner housing (paper Fig. 1): two cylinders, camera and laser, 0.3 m apart."""
    return [
        Cylinder(0.06, 0.25, (0.0, 0.15, 0.0), (1, 0, 0), 3.5, 0.8),
        Cylinder(0.06, 0.25, (0.0, -0.15, 0.0), (1, 0, 0), 3.5, 0.8),
    ]


def scanner_frame(link: str) -> str:
    """The camera's optical frame (z along the view, x right, y down), at the camera port."""
    return f'<frame name="scanner_camera" attached_to="{link}">{_pose((0.13, 0.15, 0.0), (-math.pi / 2, 0, -math.pi / 2))}</frame>'


def write_girona500(folder: Path) -> dict[str, BodyParameters]:
    parts = girona500_parts()
    body, params = _link("base_link", parts, (0.95, 0.75, 0.1, 1))
    sc, sc_params = _link("scanner", scanner_parts(), (0.9, 0.6, 0.1, 1))
    foam, foam_params = _link("trim_foam", trim_foam_parts(ECA_MASS_WET), (0.9, 0.9, 0.9, 1))
    (folder / "trim_foam.sdf").write_text(_sdf("trim_foam", foam))
    xml = [
        body,
        sc,
        f'<joint name="scanner_mount" type="fixed"><parent>base_link</parent><child>scanner</child>{_pose(*G500_SCANNER_MOUNT, relative_to="base_link")}</joint>',
        scanner_frame("scanner"),
        girona500_thruster_frames(),
        f'<frame name="arm_mount" attached_to="base_link">{_pose(*G500_ARM_MOUNT)}</frame>',
        '<frame name="dvl" attached_to="base_link"><pose>-0.3 0 -0.44 0 0 0</pose></frame>',
    ]
    (folder / "girona500.sdf").write_text(_sdf("girona500", "\n  ".join(xml)))
    return {"base_link": params, "scanner": sc_params, "trim_foam": foam_params}


# --------------------------------------------------------------------------------------
# Scenes: tanks, seabed, objects of the experiments (sec. 5).

CIRS_TANK = (16.0, 8.0, 5.0)  # m, the CIRS pool of the University of Girona (sec. 5.3)
GANTRY_TANK = (4.6, 3.6, 2.0)  # m, holds the 3.85 x 2.77 m gantry travel (sec. 3.2)


def lathe_obj(profile, n=48, name="solid") -> str:
    """A closed surface of revolution about z from a (r, z) profile, as OBJ text."""
    verts, faces = [], []
    for r, z in profile:
        for k in range(n):
            a = 2 * math.pi * k / n
            verts.append((r * math.cos(a), r * math.sin(a), z))
    rows = len(profile)
    for i in range(rows - 1):
        for k in range(n):
            a, b = i * n + k, i * n + (k + 1) % n
            c, d = a + n, b + n
            faces += [(a, b, d), (a, d, c)]
    bottom, top = len(verts), len(verts) + 1
    verts += [(0, 0, profile[0][1]), (0, 0, profile[-1][1])]
    for k in range(n):
        faces.append((bottom, (k + 1) % n, k))
        faces.append((top, (rows - 1) * n + k, (rows - 1) * n + (k + 1) % n))
    lines = [f"# {name}, generated by uvms/models/generate.py", f"o {name}"]
    lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


AMPHORA_MASS, CLAY_DENSITY = 11.0, 2000.0  # kg, kg/m^3 (terracotta)
AMPHORA_PROFILE = [  # (radius, height) in m: a Dressel-like amphora 0.6 m tall
    (0.03, 0.0),
    (0.06, 0.05),
    (0.13, 0.16),
    (0.15, 0.26),
    (0.14, 0.36),
    (0.10, 0.44),
    (0.05, 0.50),
    (0.045, 0.56),
    (0.055, 0.6),
]
CUP_PROFILE = [(0.05, 0.0), (0.055, 0.02), (0.07, 0.15), (0.075, 0.16)]


def prism_obj(edge=0.2, depth=0.2, angles_deg=(58.0, 58.0, 64.0)) -> str:
    """The triangular prism of sec. 5.1: base ``edge`` (m) between the two 58 degree angles."""
    a = math.radians(angles_deg[0])
    h = edge / 2 * math.tan(a)
    tri = [(-edge / 2, 0.0), (edge / 2, 0.0), (0.0, h)]
    verts = [(x, -depth / 2, z) for x, z in tri] + [(x, depth / 2, z) for x, z in tri]
    faces = [(0, 2, 1), (3, 4, 5), (0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4), (2, 0, 3), (2, 3, 5)]
    lines = ["# prism of sec. 5.1, generated by uvms/models/generate.py", "o prism"]
    lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in verts]
    lines += [f"f {p + 1} {q + 1} {r + 1}" for p, q, r in faces]
    return "\n".join(lines) + "\n"


def seabed_obj(size=(14.0, 6.0), cells=(56, 24), amplitude=0.04, seed=7) -> str:
    """A gently rough seabed: a grid with smooth seeded relief of ``amplitude`` (m)."""
    rng = np.random.default_rng(seed)
    nx, ny = cells
    xs = np.linspace(-size[0] / 2, size[0] / 2, nx + 1)
    ys = np.linspace(-size[1] / 2, size[1] / 2, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Z = np.zeros_like(X)
    for _ in range(6):
        kx, ky, ph = rng.uniform(0.3, 1.5), rng.uniform(0.3, 1.5), rng.uniform(0, 2 * math.pi)
        Z += amplitude / 3 * np.sin(kx * X + ky * Y + ph)
    lines = ["# seabed, generated by uvms/models/generate.py", "o seabed"]
    lines += [
        f"v {x:.4f} {y:.4f} {z:.4f}"
        for x, y, z in zip(X.ravel(), Y.ravel(), Z.ravel(), strict=True)
    ]
    for i in range(nx):
        for j in range(ny):
            a = i * (ny + 1) + j
            b, c, d = a + 1, a + ny + 1, a + ny + 2
            lines += [f"f {a + 1} {c + 1} {d + 1}", f"f {a + 1} {d + 1} {b + 1}"]
    return "\n".join(lines) + "\n"


def _tank_sdf(name, size) -> str:
    L, W, H = size
    t = 0.2
    walls = [("floor", (L, W, t), (0, 0, -H - t / 2))]
    walls += [
        ("wall_n", (t, W, H), (L / 2 + t / 2, 0, -H / 2)),
        ("wall_s", (t, W, H), (-L / 2 - t / 2, 0, -H / 2)),
    ]
    walls += [
        ("wall_w", (L, t, H), (0, W / 2 + t / 2, -H / 2)),
        ("wall_e", (L, t, H), (0, -W / 2 - t / 2, -H / 2)),
    ]
    geo = []
    for n, s, p in walls:
        g = f"<geometry><box><size>{_f(s)}</size></box></geometry>"
        geo.append(
            f'<visual name="{n}">{_pose(p)}{g}<material><diffuse>0.55 0.7 0.8 0.35</diffuse></material></visual>'
        )
        geo.append(f'<collision name="{n}">{_pose(p)}{g}</collision>')
    sep = "\n    "
    return _sdf(name, f'<link name="tank">{sep}{sep.join(geo)}\n  </link>')


def _mesh_model(name, mesh, params: BodyParameters, color, fixed=False, frames="") -> str:
    """A one-link model; ``fixed`` models (welded to the world by the builder) carry no
    inertial."""
    g = f"<geometry><mesh><uri>{mesh}</uri></mesh></geometry>"
    inertial = "" if fixed else _inertial(params)
    body = (
        f'<link name="{name}">{inertial}<visual name="v">{g}<material><diffuse>{_f(color)}</diffuse></material></visual>'
        f'<collision name="c">{g}</collision></link>{frames}'
    )
    return _sdf(name, body)


def write_scenes(folder: Path) -> dict[str, BodyParameters]:
    params = {}
    (folder / "tank.sdf").write_text(_tank_sdf("tank", CIRS_TANK))
    (folder / "gantry_tank.sdf").write_text(_tank_sdf("gantry_tank", GANTRY_TANK))
    (folder / "seabed.obj").write_text(seabed_obj())
    (folder / "seabed.sdf").write_text(
        _mesh_model("seabed", "seabed.obj", None, (0.6, 0.55, 0.4, 1), fixed=True)
    )
    (folder / "amphora.obj").write_text(
        lathe_obj(AMPHORA_PROFILE, name="amphora") + _handle_obj(len(AMPHORA_PROFILE) * 48 + 2)
    )
    # Terracotta amphora, 2000 kg/m^3 ceramic walls about 12 mm thick: about 11 kg, 5.5 L of clay.
    amphora = [
        Cylinder(0.14, 0.3, (0, 0, 0.22), (0, 0, 1), 8.0, 0.8),
        Cylinder(0.05, 0.22, (0, 0, 0.48), (0, 0, 1), 3.0, 0.8),
    ]
    # Flooded and open, it displaces only its clay (11 kg / 2000 kg/m^3), not its outer
    # shape: the shape's 20 L would float it up at 10 kg of lift.
    params["amphora"] = dataclasses.replace(
        derive(amphora, rho=RHO),
        volume=AMPHORA_MASS / CLAY_DENSITY,
        center_of_buoyancy=derive(amphora, rho=RHO).center_of_gravity,
    )
    # Grasp frame on the handle's outer bar (x = 0.13 m, z = 0.48 m), z pointing down: the
    # end-effector comes from above, as an arm hanging under the vehicle reaches best
    # (sec. 5.3's pre-grasp is then 20 cm above it); the jaws close across the bar.
    grasp = f'<frame name="grasp" attached_to="amphora">{_pose((0.13, 0, 0.48), (math.pi, 0, 0))}</frame>'
    (folder / "amphora.sdf").write_text(
        _mesh_model("amphora", "amphora.obj", params["amphora"], (0.75, 0.4, 0.25, 1), frames=grasp)
    )
    (folder / "cup.obj").write_text(lathe_obj(CUP_PROFILE, name="cup"))
    params["cup"] = derive([Cylinder(0.07, 0.16, (0, 0, 0.08), (0, 0, 1), 0.6, 0.8)], rho=RHO)
    (folder / "cup.sdf").write_text(
        _mesh_model("cup", "cup.obj", params["cup"], (0.9, 0.9, 0.95, 1))
    )
    (folder / "prism.obj").write_text(prism_obj())
    params["prism"] = derive([Cylinder(0.08, 0.2, (0, 0, 0.08), (0, 1, 0), 4.0, 0.8)], rho=RHO)
    (folder / "prism.sdf").write_text(
        _mesh_model("prism", "prism.obj", params["prism"], (0.8, 0.8, 0.8, 1))
    )
    for name, size, mass, color in (("box", (0.5, 0.4, 0.4), 30.0, (0.3, 0.5, 0.3, 1)),):
        g = f"<geometry><box><size>{_f(size)}</size></box></geometry>"
        p = derive([Sphere(0.2, (0, 0, 0), mass)], rho=RHO)
        params[name] = p
        body = (
            f'<link name="{name}">{_inertial(p)}<visual name="v">{g}<material><diffuse>{_f(color)}</diffuse>'
            f'</material></visual><collision name="c">{g}</collision></link>'
        )
        (folder / f"{name}.sdf").write_text(_sdf(name, body))
    sph = [Sphere(0.15, (0, 0, 0), 16.0)]
    params["sphere"] = derive(sph, rho=RHO)
    body, _ = _link("sphere", sph, (0.8, 0.2, 0.2, 1))
    (folder / "sphere.sdf").write_text(_sdf("sphere", body))
    # Chessboard target: 9 x 6 inner corners, 40 mm squares, on a 0.44 x 0.32 m plate.
    g = "<geometry><box><size>0.44 0.32 0.01</size></box></geometry>"
    plate = derive([Cylinder(0.17, 0.01, (0, 0, 0), (0, 0, 1), 3.0, 1.0)], rho=RHO)
    params["chessboard"] = plate
    body = (
        f'<link name="chessboard">{_inertial(plate)}<visual name="v">{g}<material><diffuse>1 1 1 1</diffuse>'
        f'</material></visual><collision name="c">{g}</collision></link>'
        '<frame name="pattern" attached_to="chessboard"><pose>-0.2 -0.14 0.005 0 0 0</pose></frame>'
    )
    (folder / "chessboard.sdf").write_text(_sdf("chessboard", body))
    return params


def _handle_obj(offset: int) -> str:
    """A loop handle on the amphora's neck: a bent tube of 8 segments, 15 mm thick."""
    r_tube, pts = 0.015, []
    for k in range(9):
        a = math.pi * k / 8
        pts.append((0.05 + 0.08 * math.sin(a), 0.0, 0.40 + 0.08 * (1 - math.cos(a)) + 0.0))
    verts, faces, n = [], [], 8
    for i, (x, y, z) in enumerate(pts):
        for j in range(n):
            b = 2 * math.pi * j / n
            verts.append((x + r_tube * math.cos(b), y + r_tube * math.sin(b), z))
        if i:
            for j in range(n):
                a0, a1 = (i - 1) * n + j, (i - 1) * n + (j + 1) % n
                faces += [(a0, a1, a1 + n), (a0, a1 + n, a0 + n)]
    out = ["o handle"] + [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in verts]
    out += [f"f {a + 1 + offset} {b + 1 + offset} {c + 1 + offset}" for a, b, c in faces]
    return "\n".join(out) + "\n"


def main() -> None:
    g500 = write_girona500(HERE / "girona500")
    _write_yaml(
        HERE / "girona500" / "hydrodynamics.yaml",
        "Girona 500 hydrodynamic and mass parameters, body frame FLU at base_link, Fossen\n"
        "ordering [u v w p q r]; generated by uvms/models/generate.py from the hull geometry.",
        g500,
    )
    eca = write_eca5e(HERE / "eca5e")
    _write_yaml(
        HERE / "eca5e" / "hydrodynamics.yaml",
        "ECA ARM 5E links: hydrodynamic and mass parameters per link frame; generated.",
        eca,
    )
    gantry = write_gantry_arm(HERE / "gantry_arm")
    _write_yaml(
        HERE / "gantry_arm" / "hydrodynamics.yaml",
        "Gantry arm links in water: hydrodynamic parameters per link frame; generated.\n"
        "The gantry carriages run above the water and get none.",
        gantry,
    )
    scenes = write_scenes(HERE / "scenes")
    _write_yaml(
        HERE / "scenes" / "hydrodynamics.yaml",
        "Free objects of the scenes: hydrodynamic parameters per body; generated.",
        scenes,
    )


if __name__ == "__main__":
    main()
