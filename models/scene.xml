<!--
  The arena around the robot: floor, lights, cameras. Walls and obstacles depend on the
  scenario and are added by `tracking.world.build_spec` (walls at `arena.bounds`, one
  cylinder per circle in `arena.obstacles`); the top camera is placed there to frame the
  bounds. Static arena geoms have conaffinity 0: they touch the robot, never each other.
  The floor has contype 1 (the wheels, chassis and caster); walls and obstacles contype 2
  (the robot's bumper only).
-->
<mujoco model="diffdrive arena">
  <include file="diffdrive.xml"/>

  <statistic center="0 0 0" extent="4"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.35 0.35 0.35" specular="0 0 0"/>
    <global azimuth="-90" elevation="-60" offwidth="1920" offheight="1080"/>
    <quality shadowsize="2048"/>
  </visual>

  <default>
    <default class="arena">
      <geom contype="1" conaffinity="0" group="1"/>
      <!-- Walls and obstacles are smooth (friction 0.2, by priority over the robot's 1.0):
           a robot pushed against one slides along it instead of being pinned. -->
      <default class="wall">
        <geom type="box" material="wall" priority="1" friction="0.2 0.005 0.0001"
          contype="2"/>
      </default>
      <default class="obstacle">
        <geom type="cylinder" material="obstacle" priority="1" friction="0.2 0.005 0.0001"
          contype="2"/>
      </default>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86"
      rgb2="0.74 0.76 0.78" width="512" height="512" mark="edge" markrgb="0.6 0.62 0.65"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0"/>
    <material name="wall" rgba="0.45 0.45 0.5 1"/>
    <material name="obstacle" rgba="0.8 0.2 0.2 1"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" class="arena" type="plane" size="5 5 1" material="grid"
      group="0"/>
    <camera name="top" pos="0 0 8" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <camera name="overview" pos="0 -6.5 6" xyaxes="1 0 0 0 0.68 0.73" fovy="45"/>
  </worldbody>
</mujoco>
