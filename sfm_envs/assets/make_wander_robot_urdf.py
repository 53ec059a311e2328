"""Generate the URDF of the wandering differential-drive robot (a Kobuki-sized round base).

Run ``python -m sfm_envs.assets.make_wander_robot_urdf`` to rewrite
``sfm_envs/assets/wander_robot.urdf``; :func:`wander_robot_urdf` returns the same text.

Dimensions
----------
Chosen to match the Yujin Robot *Kobuki* base (the TurtleBot 2 base), a round robot with two
driven wheels on a diameter, front and rear casters, wheel encoders and a bumper. Figures from the
Kobuki user guide and the ``kobuki_description`` URDF (BSD, Yujin Robot / ROS):

* body: a cylinder of radius 0.178 m and height 0.109 m (``BODY_RADIUS``, ``BODY_HEIGHT``);
* wheels: radius 0.035 m, width 0.0206 m, separation (track) 0.230 m (``WHEEL_RADIUS``,
  ``WHEEL_WIDTH``, ``WHEEL_SEPARATION``);
* total mass about 2.35 kg (body ``BODY_MASS`` 2.1 kg plus wheels and casters);
* maximum translational speed 0.7 m/s. The environment uses 0.5 m/s at full action
  (``sfm_envs.robots.wander_robot.MAX_WHEEL_LINEAR_SPEED``).

Modelling choices (not from the sources)
----------------------------------------
* ``base_link`` frame: on the wheel axis, midway between the wheels, ``WHEEL_RADIUS`` above the
  floor when the robot stands; x forward, y to the left, z up. The body's inertial origin is at
  the link origin (a low centre of mass) so that PyBullet's base frame (the inertial frame) and
  the URDF link frame coincide; ``rayTestBatch(parentObjectUniqueId=robot)`` uses that frame.
* The body cylinder's bottom is ``GROUND_CLEARANCE`` above the floor, so only wheels and casters
  touch it; any contact of ``base_link`` is therefore a bump (the simulated bumper is a full
  360-degree skirt, where the Kobuki's covers the front half).
* Wheel *collision* shapes are spheres of the wheel radius (a single, smooth contact point with
  the floor; Bullet's cylinder-plane contact jitters); the visuals are cylinders. The spheres stay
  inside the body's footprint.
* Casters: two frictionless spheres (friction set to 0 by the robot class), front and rear, on
  fixed joints; their radius ``CASTER_RADIUS`` puts their bottom on the floor.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "wander_robot_urdf", "BODY_RADIUS", "BODY_HEIGHT", "BODY_MASS", "GROUND_CLEARANCE",
    "WHEEL_RADIUS", "WHEEL_WIDTH", "WHEEL_SEPARATION", "WHEEL_MASS", "CASTER_RADIUS",
    "CASTER_OFFSET", "CASTER_MASS", "URDF_PATH",
]

BODY_RADIUS = 0.178  # m
BODY_HEIGHT = 0.109  # m
BODY_MASS = 2.1  # kg
GROUND_CLEARANCE = 0.015  # m, floor to the bottom of the body
WHEEL_RADIUS = 0.035  # m
WHEEL_WIDTH = 0.0206  # m
WHEEL_SEPARATION = 0.230  # m
WHEEL_MASS = 0.1  # kg
CASTER_RADIUS = 0.012  # m
CASTER_OFFSET = 0.13  # m, along x from the wheel axis (front +, rear -)
CASTER_MASS = 0.025  # kg

URDF_PATH = Path(__file__).with_name("wander_robot.urdf")


def _cyl_inertia(m: float, r: float, h: float) -> tuple[float, float, float]:
    """Principal inertias (kg m^2) of a solid cylinder along z: ``(ixx, iyy, izz)``."""
    side = m * (3 * r * r + h * h) / 12.0
    return side, side, 0.5 * m * r * r


def _sphere_inertia(m: float, r: float) -> float:
    return 0.4 * m * r * r


def wander_robot_urdf() -> str:
    """The robot's URDF as a string (SI units, frames as in the module docstring)."""
    body_z = -WHEEL_RADIUS + GROUND_CLEARANCE + BODY_HEIGHT / 2  # body centre in base_link
    bixx, biyy, bizz = _cyl_inertia(BODY_MASS, BODY_RADIUS, BODY_HEIGHT)
    # wheel inertia about its own axis (the cylinder's z); the wheel link's z is the axle
    wixx, wiyy, wizz = _cyl_inertia(WHEEL_MASS, WHEEL_RADIUS, WHEEL_WIDTH)
    ci = _sphere_inertia(CASTER_MASS, CASTER_RADIUS)
    caster_z = -WHEEL_RADIUS + CASTER_RADIUS
    half_pi = 1.5707963267948966

    def wheel(name: str, y: float) -> str:
        return f"""
  <link name="{name}_wheel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="{WHEEL_MASS}"/>
      <inertia ixx="{wixx:.6e}" ixy="0" ixz="0" iyy="{wiyy:.6e}" iyz="0" izz="{wizz:.6e}"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="{WHEEL_RADIUS}" length="{WHEEL_WIDTH}"/></geometry>
      <material name="tyre"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="{WHEEL_RADIUS}"/></geometry>
    </collision>
  </link>
  <joint name="{name}_wheel_joint" type="continuous">
    <parent link="base_link"/>
    <child link="{name}_wheel"/>
    <!-- the wheel link's z axis is the axle, pointing to the robot's left (+y) -->
    <origin xyz="0 {y} 0" rpy="{-half_pi} 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="1.0" velocity="30.0"/>
  </joint>"""

    def caster(name: str, x: float) -> str:
        return f"""
  <link name="{name}_caster">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="{CASTER_MASS}"/>
      <inertia ixx="{ci:.6e}" ixy="0" ixz="0" iyy="{ci:.6e}" iyz="0" izz="{ci:.6e}"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="{CASTER_RADIUS}"/></geometry>
      <material name="caster"><color rgba="0.6 0.6 0.6 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="{CASTER_RADIUS}"/></geometry>
    </collision>
  </link>
  <joint name="{name}_caster_joint" type="fixed">
    <parent link="base_link"/>
    <child link="{name}_caster"/>
    <origin xyz="{x} 0 {caster_z}" rpy="0 0 0"/>
  </joint>"""

    return f"""<?xml version="1.0"?>
<!-- Generated by sfm_envs/assets/make_wander_robot_urdf.py; do not edit by hand.
     A Kobuki-sized differential-drive robot (dimensions and sources in the generator). -->
<robot name="wander_robot">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="{BODY_MASS}"/>
      <inertia ixx="{bixx:.6e}" ixy="0" ixz="0" iyy="{biyy:.6e}" iyz="0" izz="{bizz:.6e}"/>
    </inertial>
    <visual>
      <origin xyz="0 0 {body_z:.6f}" rpy="0 0 0"/>
      <geometry><cylinder radius="{BODY_RADIUS}" length="{BODY_HEIGHT}"/></geometry>
      <material name="shell"><color rgba="0.85 0.85 0.9 1"/></material>
    </visual>
    <visual>
      <!-- a dark mark on the front so the heading shows in renderings -->
      <origin xyz="{BODY_RADIUS - 0.04:.4f} 0 {body_z + BODY_HEIGHT / 2:.6f}" rpy="0 0 0"/>
      <geometry><box size="0.06 0.04 0.004"/></geometry>
      <material name="mark"><color rgba="0.8 0.1 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 {body_z:.6f}" rpy="0 0 0"/>
      <geometry><cylinder radius="{BODY_RADIUS}" length="{BODY_HEIGHT}"/></geometry>
    </collision>
  </link>{wheel("left", WHEEL_SEPARATION / 2)}{wheel("right", -WHEEL_SEPARATION / 2)}\
{caster("front", CASTER_OFFSET)}{caster("rear", -CASTER_OFFSET)}
</robot>
"""


def main() -> None:
    """Rewrite ``wander_robot.urdf`` next to this script."""
    URDF_PATH.write_text(wander_robot_urdf())
    print(f"wrote {URDF_PATH}")


if __name__ == "__main__":
    main()
