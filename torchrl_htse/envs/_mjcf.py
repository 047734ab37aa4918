"""MJCF model of a point mass in a :class:`NavigationLayout`."""

from __future__ import annotations

import mujoco

from ._layout import NavigationLayout

#: Physics step of the MJCF model (seconds). An environment step is ``frame_skip`` of these (default 2,
#: dt = 0.05 s): few physics steps per env step are cheap, and at 1 m/s the agent moves 2.5 cm per physics
#: step, well under the 10 cm walls (measurements: docs/performance.md#environments).
TIMESTEP = 0.025
#: Radius of the point mass (metres).
AGENT_RADIUS = 0.05
#: Gain of the velocity servos that realise the commanded increments.
SERVO_GAIN = 20.0


def navigation_mjcf(layout: NavigationLayout, max_speed: float) -> str:
    """MJCF text of a point mass (two slide joints, two velocity servos) among the layout's walls."""
    geoms = []
    for i, box in enumerate(layout.boundary_walls() + layout.walls):
        kind = "boundary" if i < 4 else "wall"
        rgba = "0.5 0.5 0.5 1" if kind == "boundary" else "0.8 0.2 0.2 1"
        geoms.append(
            f'<geom name="{kind}_{i}" type="box" pos="{box.x} {box.y} 0" size="{box.hx} {box.hy} 0.1" rgba="{rgba}"/>'
        )
    gx, gy = layout.goal
    return f"""
<mujoco model="{layout.name}">
  <option timestep="{TIMESTEP}" gravity="0 0 0" integrator="implicitfast"/>
  <default>
    <geom contype="1" conaffinity="1" friction="0.5 0.005 0.0001"/>
  </default>
  <worldbody>
    {chr(10).join("    " + g for g in geoms).strip()}
    <site name="goal" pos="{gx} {gy} 0" size="{layout.goal_radius}" rgba="0 1 0 0.4"/>
    <body name="agent" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <geom name="agent" type="sphere" size="{AGENT_RADIUS}" mass="1.0" rgba="0.2 0.2 1 1"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="vx" joint="x" kv="{SERVO_GAIN}" ctrlrange="{-max_speed} {max_speed}" ctrllimited="true"/>
    <velocity name="vy" joint="y" kv="{SERVO_GAIN}" ctrlrange="{-max_speed} {max_speed}" ctrllimited="true"/>
  </actuator>
</mujoco>
"""


def navigation_model(layout: NavigationLayout, max_speed: float) -> mujoco.MjModel:
    """Compiled MuJoCo model of the layout."""
    return mujoco.MjModel.from_xml_string(navigation_mjcf(layout, max_speed))


def render_model(layout: NavigationLayout) -> mujoco.MjModel:
    """The layout's model for pictures only: the same bodies over a light floor, lit from above.

    Kept apart from :func:`navigation_model` so that what is drawn never changes the simulated physics.
    """
    x0, x1, y0, y1 = layout.arena
    extras = f"""
    <light pos="{(x0 + x1) / 2} {(y0 + y1) / 2} 5" dir="0 0 -1" diffuse="0.8 0.8 0.8" directional="true"/>
    <geom name="floor" type="plane" pos="{(x0 + x1) / 2} {(y0 + y1) / 2} -0.1" size="{x1 - x0} {y1 - y0} 0.1"
          rgba="0.93 0.93 0.9 1" contype="0" conaffinity="0"/>"""
    xml = navigation_mjcf(layout, 1.0).replace("<worldbody>", "<worldbody>" + extras, 1)
    xml = xml.replace("<option", '<visual><headlight ambient="0.45 0.45 0.45"/></visual>\n  <option', 1)
    return mujoco.MjModel.from_xml_string(xml)
