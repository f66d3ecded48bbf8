"""MJCF generation: ground, light, AprilTag boxes and the quadrotor with its downward camera.

Textures are PNG bytes generated at start (:mod:`services.sim.tags`) and handed to MuJoCo as
in-memory assets. The quadrotor is a 1.5 kg X-frame (hector_quadrotor's size): a free joint, four
thrust actuators at the rotor sites whose gear also carries the rotor drag torque about the rotor
axis (alternating spin: that is the yaw torque), and the camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco

from services.sim.camera import CAMERA_NAME, CameraConfig
from services.sim.tags import tag_texture_png
from services.sim.world import TAG_THICKNESS, World

BODY_NAME = "quad"
ROBOT_GEOM_GROUP = 1  # hidden from the onboard camera
TAG_GEOM_PREFIX = "tag_"


@dataclass(frozen=True)
class QuadParams:
    """Airframe, close to hector_quadrotor."""

    mass: float = 1.5  # kg
    inertia: tuple[float, float, float] = (0.01152, 0.01152, 0.0218)  # kg m^2, body principal axes
    arm: float = 0.2  # m, centre to rotor
    rotor_max_thrust: float = 9.0  # N per rotor (thrust/weight ~2.4)
    drag_torque_coef: float = 0.016  # m: rotor yaw torque per newton of thrust
    hull_half: tuple[float, float, float] = (0.08, 0.08, 0.025)  # m

    def rotor_positions(self) -> list[tuple[float, float, float]]:
        """Body-frame rotor positions, X configuration: front-left, rear-left, rear-right,
        front-right (counter-clockwise seen from above)."""
        out = []
        for i in range(4):
            a = math.radians(45.0 + 90.0 * i)
            out.append((self.arm * math.cos(a), self.arm * math.sin(a), 0.0))
        return out

    def rotor_spin(self) -> list[float]:
        """+1: rotor reaction torque about +z (body), -1: about -z. Alternating."""
        return [1.0, -1.0, 1.0, -1.0]


def physics_timestep(rate_hz: float, dt_max: float) -> tuple[float, int]:
    """A timestep <= ``dt_max`` that divides the camera period exactly: (dt, steps per frame).
    Frames then fall on exact physics steps and are exactly periodic."""
    period = 1.0 / rate_hz
    n = max(1, math.ceil(round(period / dt_max, 9)))
    return period / n, n


def _f(v: float) -> str:
    return repr(float(v))


def build_mjcf(world: World, camera: CameraConfig, quad: QuadParams, timestep: float) -> str:
    amb, dif = world.light.ambient, world.light.diffuse
    g = world.ground.rgb
    assets, tag_geoms = [], []
    for t in world.tags:
        name = f"{TAG_GEOM_PREFIX}{t.id}"
        assets.append(f'<texture name="{name}" type="2d" file="{name}.png"/>')
        assets.append(f'<material name="{name}" texture="{name}" specular="0" shininess="0" '
                      f'reflectance="0" rgba="1 1 1 1"/>')
        half = t.face_size / 2
        # A box's +z face shows the PNG with its top toward geom +y and its left toward geom -x;
        # turning the geom by yaw - 90 deg puts the print's top toward the tag's yaw direction.
        yaw_geom = t.yaw - math.pi / 2
        tag_geoms.append(
            f'<geom name="{name}" type="box" pos="{_f(t.x)} {_f(t.y)} {_f(TAG_THICKNESS / 2)}" '
            f'euler="0 0 {_f(yaw_geom)}" size="{_f(half)} {_f(half)} {_f(TAG_THICKNESS / 2)}" '
            f'material="{name}" contype="0" conaffinity="0" group="0"/>')
    hx, hy, hz = quad.hull_half
    rotors, motors = [], []
    for i, ((x, y, z), s) in enumerate(zip(quad.rotor_positions(), quad.rotor_spin(), strict=True)):
        rotors.append(f'<site name="rotor{i}" pos="{_f(x)} {_f(y)} {_f(z)}" size="0.01"/>')
        rotors.append(f'<geom name="arm{i}" type="capsule" fromto="0 0 0 {_f(x)} {_f(y)} {_f(z)}" '
                      f'size="0.01" group="{ROBOT_GEOM_GROUP}" rgba="0.2 0.2 0.2 1"/>')
        rotors.append(f'<geom name="prop{i}" type="cylinder" pos="{_f(x)} {_f(y)} 0.015" '
                      f'size="0.1 0.004" contype="0" conaffinity="0" group="{ROBOT_GEOM_GROUP}" '
                      f'rgba="0.8 0.1 0.1 0.5"/>')
        motors.append(f'<motor name="rotor{i}" site="rotor{i}" '
                      f'gear="0 0 1 0 0 {_f(s * quad.drag_torque_coef)}" '
                      f'ctrlrange="0 {_f(quad.rotor_max_thrust)}"/>')
    ix, iy, iz = quad.inertia
    render_w, render_h = camera.render_size  # a distorted lens renders a wider pinhole image
    off_w = max(render_w * camera.supersample, 640)  # the GL buffer: supersampled size
    off_h = max(render_h * camera.supersample, 480)
    return f"""<mujoco model="aerial_ibvs">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(timestep)}"/>
  <statistic extent="2" center="0 0 1"/>
  <visual>
    <global offwidth="{off_w}" offheight="{off_h}"/>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="{_f(camera.znear / 2)}" zfar="50"/>
    <headlight ambient="{_f(amb)} {_f(amb)} {_f(amb)}" diffuse="0 0 0" specular="0 0 0" active="1"/>
  </visual>
  <asset>
    {chr(10).join('    ' + a for a in assets).strip()}
  </asset>
  <worldbody>
    <!-- the plane's third size is its render grid spacing: 0.1 m made 640x480 frames 2x slower -->
    <light name="sun" directional="true" pos="0 0 20" dir="0 0 -1" diffuse="{_f(dif)} {_f(dif)} {_f(dif)}"
           specular="0 0 0" ambient="0 0 0" castshadow="false"/>
    <geom name="ground" type="plane" size="60 60 10" rgba="{_f(g[0])} {_f(g[1])} {_f(g[2])} 1"/>
    {chr(10).join('    ' + a for a in tag_geoms).strip()}
    <body name="{BODY_NAME}" pos="0 0 1">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="{_f(quad.mass)}" diaginertia="{_f(ix)} {_f(iy)} {_f(iz)}"/>
      <geom name="hull" type="box" size="{_f(hx)} {_f(hy)} {_f(hz)}" group="{ROBOT_GEOM_GROUP}"
            rgba="0.3 0.3 0.35 1"/>
      {chr(10).join('      ' + a for a in rotors).strip()}
      <site name="imu" pos="0 0 0" size="0.01"/>
      <camera name="{CAMERA_NAME}" pos="0 0 {_f(camera.mount_z)}" xyaxes="0 -1 0 1 0 0"
              fovy="{_f(camera.render_fovy_deg)}"/>
    </body>
  </worldbody>
  <actuator>
    {chr(10).join('    ' + a for a in motors).strip()}
  </actuator>
</mujoco>
"""


def build_model(world: World, camera: CameraConfig, quad: QuadParams,
                timestep: float) -> tuple[mujoco.MjModel, str]:
    """Compile the MJCF with in-memory tag textures; returns (model, xml)."""
    xml = build_mjcf(world, camera, quad, timestep)
    assets = {f"{TAG_GEOM_PREFIX}{t.id}.png": tag_texture_png(t.id, t.family) for t in world.tags}
    return mujoco.MjModel.from_xml_string(xml, assets), xml
