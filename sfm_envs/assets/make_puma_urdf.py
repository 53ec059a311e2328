"""Generate the PUMA 560 URDF (with wrist F/T sensor and tool) from DH and dynamic parameters.

Run ``python -m sfm_envs.assets.make_puma_urdf`` to rewrite ``sfm_envs/assets/puma560.urdf``
(the default tool: no payload). Environments call :func:`puma_urdf` with their own payload.

Sources
-------
* Kinematic (standard DH) and dynamic parameters: P. Corke and B. Armstrong-Helouvry, "A search
  for consensus among model parameters reported for the PUMA 560 robot", Proc. IEEE ICRA 1994,
  pp. 1608-1613; B. Armstrong, O. Khatib and J. Burdick, "The explicit dynamic model and inertial
  parameters of the PUMA 560 arm", Proc. IEEE ICRA 1986, pp. 510-518. The numbers below are the
  ones in the MIT-licensed Robotics Toolbox for Python, ``roboticstoolbox/models/DH/Puma560.py``
  (P. Corke, J. Haviland), with 0.672 m from the mounting surface to the shoulder axis.
* Joint limits: as in that model (Wang & Chen, IEEE Trans. RA 7(4), 1991).

Conventions
-----------
* Standard DH: ``T_{i-1,i}(q) = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``. URDF rotates a joint *after*
  its origin, so URDF link ``link{i}`` is DH frame ``{i-1}`` rotated by ``Rz(q_i)``; the fixed part
  ``Tz(d_i) Tx(a_i) Rx(alpha_i)`` becomes the origin of the next joint. DH frame ``{i}`` is
  therefore ``link{i}`` composed with ``Tz(d_i) Tx(a_i) Rx(alpha_i)``, and the centre of mass
  ``r_i`` and inertia ``I_i`` (given in DH frame ``{i}``) are mapped into ``link{i}``.
* ``base_link`` is DH frame ``{0}`` on the mounting surface (z up).
* Zero masses get ``MIN_MASS`` and zero principal inertias ``MIN_INERTIA`` (Bullet needs them
  positive). Link 1's mass is 0 in the sources (it does not enter the dynamics). The published
  inertias of links 1 and 3 violate the triangle inequality, which Bullet answers by zeroing
  them; :func:`physical_inertia` raises the smallest moment just enough.
* Motor armature inertia, gear ratios and friction of the sources are not modelled: joints are
  driven by PyBullet velocity motors with the effort limits below.
* The wrist force/torque sensor: a fixed joint ``ft_sensor`` from ``link6`` to ``tool`` at
  ``SENSOR_OFFSET`` along z of DH frame {6}. Its child frame (``tool`` link frame, "the sensor
  frame") has the axes of DH frame {6}; its origin is the tool-side face of the sensor.
* The ``tool`` link carries an adapter (mass ``ADAPTER_MASS`` at ``ADAPTER_COM``), an end plate
  (the only collision shape of the robot: a box ``PLATE_SIZE`` centred at ``PLATE_CENTER``), and
  an optional point-like proof mass ``payload_mass`` at ``payload_offset`` (sensor frame, m). Their
  combined mass, centre of mass and inertia form the link's inertial.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = [
    "DH_A", "DH_D", "DH_ALPHA", "LINK_MASS", "LINK_COM", "LINK_INERTIA", "JOINT_LIMITS",
    "EFFORT_LIMITS", "VELOCITY_LIMITS", "SENSOR_OFFSET", "ADAPTER_MASS", "ADAPTER_COM",
    "PLATE_SIZE", "PLATE_CENTER", "MIN_MASS", "MIN_INERTIA", "tool_inertial", "puma_urdf",
    "dh_link_params", "physical_inertia",
]

DEG = math.pi / 180.0

# Standard DH parameters (m, rad).
DH_A = (0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0)
DH_D = (0.672, 0.0, 0.15005, 0.4318, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, 0.0)
# Link masses (kg), centres of mass in DH frame {i} (m), inertia about the centre of mass in DH
# frame {i} axes as [Ixx, Iyy, Izz, Ixy, Iyz, Ixz] (kg m^2).
LINK_MASS = (0.0, 17.4, 4.8, 0.82, 0.34, 0.09)
LINK_COM = (
    (0.0, 0.0, 0.0),
    (-0.3638, 0.006, 0.2275),
    (-0.0203, -0.0141, 0.070),
    (0.0, 0.019, 0.0),
    (0.0, 0.0, 0.0),
    (0.0, 0.0, 0.032),
)
LINK_INERTIA = (
    (0.0, 0.35, 0.0, 0.0, 0.0, 0.0),
    (0.13, 0.524, 0.539, 0.0, 0.0, 0.0),
    (0.066, 0.086, 0.0125, 0.0, 0.0, 0.0),
    (1.8e-3, 1.3e-3, 1.8e-3, 0.0, 0.0, 0.0),
    (0.3e-3, 0.4e-3, 0.3e-3, 0.0, 0.0, 0.0),
    (0.15e-3, 0.15e-3, 0.04e-3, 0.0, 0.0, 0.0),
)
JOINT_LIMITS = (
    (-160 * DEG, 160 * DEG),
    (-45 * DEG, 225 * DEG),
    (-225 * DEG, 45 * DEG),
    (-110 * DEG, 170 * DEG),
    (-100 * DEG, 100 * DEG),
    (-266 * DEG, 266 * DEG),
)
# Motor effort (N m) and speed (rad/s) limits: round figures of the order of the PUMA 560's
# peak joint torques and speeds (an assumption of this model, not a published table).
EFFORT_LIMITS = (100.0, 190.0, 90.0, 25.0, 20.0, 20.0)
VELOCITY_LIMITS = (2.0, 2.0, 2.0, 4.0, 4.0, 4.0)

MIN_MASS = 1e-3
MIN_INERTIA = 1e-5

SENSOR_OFFSET = 0.056  # m along z6: wrist centre to the sensor's tool-side face
ADAPTER_MASS = 0.1  # kg
ADAPTER_COM = (0.0, 0.0, 0.03)  # sensor frame, m
PLATE_SIZE = (0.08, 0.08, 0.01)  # m, box edge lengths
PLATE_CENTER = (0.0, 0.0, 0.075)  # sensor frame, m; the plate's face is at z = 0.08


def dh_link_params() -> list[dict[str, object]]:
    """The parameter table as a list of 6 dicts (a, d, alpha, mass, com, inertia, limits)."""
    return [
        {
            "a": DH_A[i], "d": DH_D[i], "alpha": DH_ALPHA[i], "mass": LINK_MASS[i],
            "com": LINK_COM[i], "inertia": LINK_INERTIA[i], "limits": JOINT_LIMITS[i],
        }
        for i in range(6)
    ]


def physical_inertia(inertia6: Sequence[float]) -> tuple[float, ...]:
    """The inertia ``[Ixx, Iyy, Izz, Ixy, Iyz, Ixz]`` as loaded into Bullet (kg m^2).

    Zero principal moments become ``MIN_INERTIA``. The published values of links 1 and 3 violate
    the triangle inequality (``Iyy > Ixx + Izz``), which Bullet answers by zeroing the inertia; the
    smallest moment is raised just enough (+1 % of the deficit) to make the tensor physical, until
    no inequality is violated. Link 1 only turns about its y axis (joint 1), so its Ixx and Izz
    (raised to 0.353 and 0.0035 kg m^2) never enter the dynamics; link 3's Izz rises from 0.0125
    to 0.0201 kg m^2.
    """
    d = [max(float(v), MIN_INERTIA) for v in inertia6[:3]]
    for _ in range(4):
        for k in range(3):
            deficit = d[k] - sum(d[j] for j in range(3) if j != k)
            if deficit > 0:
                j_min = min((j for j in range(3) if j != k), key=lambda j: d[j])
                d[j_min] += deficit * 1.01 + 1e-9
    return (d[0], d[1], d[2], *[float(v) for v in inertia6[3:]])


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _fmt(values: Sequence[float]) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def tool_inertial(
    payload_mass: float = 0.0, payload_offset: Sequence[float] = (0.0, 0.0, 0.1)
) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass (kg), centre of mass (3,) and inertia about it (3, 3) of everything on the tool side.

    All in the sensor frame. The adapter and plate are a solid box-like body of mass
    ``ADAPTER_MASS``; the proof mass is a small solid sphere of radius 2 cm.
    """
    m_p = float(payload_mass)
    r_p = np.asarray(payload_offset, dtype=float)
    if not np.isfinite(m_p) or m_p < 0:
        raise ValueError(f"payload_mass={payload_mass!r} kg must be finite and >= 0.")
    if r_p.shape != (3,) or not np.all(np.isfinite(r_p)):
        raise ValueError(
            f"payload_offset={payload_offset!r} must be 3 finite numbers (m, sensor frame)."
        )
    if np.linalg.norm(r_p) > 0.5:
        raise ValueError(f"payload_offset={payload_offset!r}: keep the moment arm within 0.5 m.")
    m_a = ADAPTER_MASS
    r_a = np.asarray(ADAPTER_COM, dtype=float)
    sx, sy, sz = 0.08, 0.08, 0.06
    i_a = m_a / 12.0 * np.diag([sy**2 + sz**2, sx**2 + sz**2, sx**2 + sy**2])
    i_p = np.eye(3) * 0.4 * m_p * 0.02**2
    mass = m_a + m_p
    com = (m_a * r_a + m_p * r_p) / mass

    def shifted(i_c: np.ndarray, m: float, r: np.ndarray) -> np.ndarray:
        d = r - com
        return i_c + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))

    inertia = shifted(i_a, m_a, r_a) + shifted(i_p, m_p, r_p)
    return mass, com, inertia


def _inertial_xml(mass: float, xyz: Sequence[float], rpy: Sequence[float],
                  inertia6: Sequence[float]) -> str:
    ixx, iyy, izz, ixy, iyz, ixz = inertia6
    return (
        f'    <inertial>\n      <origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>\n'
        f'      <mass value="{mass:.10g}"/>\n'
        f'      <inertia ixx="{ixx:.10g}" ixy="{ixy:.10g}" ixz="{ixz:.10g}" iyy="{iyy:.10g}" '
        f'iyz="{iyz:.10g}" izz="{izz:.10g}"/>\n    </inertial>\n'
    )


def _capsule_visual(p0: np.ndarray, p1: np.ndarray, radius: float, material: str) -> str:
    """A cylinder from p0 to p1 (link frame) for the TinyRenderer / GUI."""
    v = p1 - p0
    length = float(np.linalg.norm(v))
    if length < 1e-6:
        return (
            f'    <visual>\n      <origin xyz="{_fmt(p0)}"/>\n      <geometry><sphere '
            f'radius="{radius:.4g}"/></geometry>\n      <material name="{material}"/>\n'
            "    </visual>\n"
        )
    z = v / length
    pitch = math.acos(max(-1.0, min(1.0, z[2])))
    yaw = math.atan2(z[1], z[0])
    mid = (p0 + p1) / 2
    return (
        f'    <visual>\n      <origin xyz="{_fmt(mid)}" rpy="0 {pitch:.10g} {yaw:.10g}"/>\n'
        f'      <geometry><cylinder radius="{radius:.4g}" length="{length:.6g}"/></geometry>\n'
        f'      <material name="{material}"/>\n    </visual>\n'
    )


def puma_urdf(
    payload_mass: float = 0.0, payload_offset: Sequence[float] = (0.0, 0.0, 0.1)
) -> str:
    """The URDF text of the PUMA 560 with wrist sensor, tool and proof mass.

    ``payload_mass`` in kg (>= 0), ``payload_offset`` (3,) in m in the sensor frame.
    """
    mass_t, com_t, inertia_t = tool_inertial(payload_mass, payload_offset)
    out = [
        '<?xml version="1.0"?>\n',
        "<!-- Generated by sfm_envs/assets/make_puma_urdf.py; do not edit by hand. -->\n",
        "<!-- PUMA 560: Corke & Armstrong-Helouvry 1994; Armstrong, Khatib & Burdick 1986; "
        "values as in the Robotics Toolbox for Python Puma560 model (MIT). -->\n",
        '<robot name="puma560">\n',
        '  <material name="grey"><color rgba="0.6 0.6 0.65 1"/></material>\n',
        '  <material name="orange"><color rgba="0.9 0.5 0.1 1"/></material>\n',
        '  <material name="dark"><color rgba="0.2 0.2 0.25 1"/></material>\n',
        '  <link name="base_link">\n',
        _inertial_xml(5.0, (0, 0, 0.3), (0, 0, 0), (0.2, 0.2, 0.05, 0, 0, 0)),
        _capsule_visual(np.zeros(3), np.array([0.0, 0.0, DH_D[0]]), 0.08, "grey"),
        "  </link>\n",
    ]
    for i in range(6):
        a, d, alpha = DH_A[i], DH_D[i], DH_ALPHA[i]
        fixed_t = np.array([a, 0.0, d])
        rot = _rot_x(alpha)
        m = max(LINK_MASS[i], MIN_MASS)
        com = fixed_t + rot @ np.asarray(LINK_COM[i])
        inertia = physical_inertia(LINK_INERTIA[i])
        out.append(f'  <link name="link{i + 1}">\n')
        out.append(_inertial_xml(m, com, (alpha, 0.0, 0.0), inertia))
        # visuals: from this joint's axis along d then along a
        p_mid = np.array([0.0, 0.0, d])
        radius = 0.06 if i < 3 else 0.035
        color = "orange" if i % 2 else "grey"
        if i == 0:
            out.append(_capsule_visual(np.zeros(3), np.array([0, 0, 0.0]), 0.09, color))
        else:
            out.append(_capsule_visual(np.zeros(3), p_mid, radius, color))
        out.append(_capsule_visual(p_mid, fixed_t, radius, color))
        out.append("  </link>\n")
        parent = "base_link" if i == 0 else f"link{i}"
        if i == 0:
            o_xyz, o_rpy = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        else:
            o_xyz = (DH_A[i - 1], 0.0, DH_D[i - 1])
            o_rpy = (DH_ALPHA[i - 1], 0.0, 0.0)
        lo, hi = JOINT_LIMITS[i]
        out.append(
            f'  <joint name="joint{i + 1}" type="revolute">\n'
            f'    <parent link="{parent}"/>\n    <child link="link{i + 1}"/>\n'
            f'    <origin xyz="{_fmt(o_xyz)}" rpy="{_fmt(o_rpy)}"/>\n'
            '    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{lo:.10g}" upper="{hi:.10g}" effort="{EFFORT_LIMITS[i]:.6g}" '
            f'velocity="{VELOCITY_LIMITS[i]:.6g}"/>\n'
            '    <dynamics damping="0" friction="0"/>\n'
            "  </joint>\n"
        )
    # tool side of the sensor
    it = inertia_t
    out.append('  <link name="tool">\n')
    out.append(_inertial_xml(mass_t, com_t, (0, 0, 0),
                             (it[0, 0], it[1, 1], it[2, 2], it[0, 1], it[1, 2], it[0, 2])))
    out.append(
        _capsule_visual(np.zeros(3), np.array([0.0, 0.0, PLATE_CENTER[2]]), 0.03, "dark")
    )
    out.append(
        f'    <visual>\n      <origin xyz="{_fmt(PLATE_CENTER)}"/>\n'
        f'      <geometry><box size="{_fmt(PLATE_SIZE)}"/></geometry>\n'
        '      <material name="dark"/>\n    </visual>\n'
        f'    <collision>\n      <origin xyz="{_fmt(PLATE_CENTER)}"/>\n'
        f'      <geometry><box size="{_fmt(PLATE_SIZE)}"/></geometry>\n    </collision>\n'
    )
    if payload_mass > 0:
        out.append(
            f'    <visual>\n      <origin xyz="{_fmt(payload_offset)}"/>\n'
            '      <geometry><sphere radius="0.02"/></geometry>\n'
            '      <material name="orange"/>\n    </visual>\n'
        )
    out.append("  </link>\n")
    # DH frame {6} = link6 * Tz(d6) Tx(a6) Rx(alpha6); the sensor face SENSOR_OFFSET along z6.
    rot6 = _rot_x(DH_ALPHA[5])
    s_xyz = np.array([DH_A[5], 0.0, DH_D[5]]) + rot6 @ np.array([0.0, 0.0, SENSOR_OFFSET])
    out.append(
        '  <joint name="ft_sensor" type="fixed">\n'
        '    <parent link="link6"/>\n    <child link="tool"/>\n'
        f'    <origin xyz="{_fmt(s_xyz)}" rpy="{_fmt((DH_ALPHA[5], 0.0, 0.0))}"/>\n'
        "  </joint>\n"
    )
    out.append("</robot>\n")
    return "".join(out)


DEFAULT_PATH = Path(__file__).with_name("puma560.urdf")


def main() -> None:
    """Rewrite ``sfm_envs/assets/puma560.urdf`` (no payload)."""
    DEFAULT_PATH.write_text(puma_urdf())
    print(f"wrote {DEFAULT_PATH}")


if __name__ == "__main__":
    main()
