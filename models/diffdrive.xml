<!--
  A small differential-drive research robot (about 0.2 m across).

  The frame of body `base` sits at the midpoint of the wheel axle, at axle height: its
  (x, y, yaw) is the pose (px, py, θ) of the kinematic model. Two hinged drive wheels with
  velocity actuators, one passive ball caster behind the axle, the chassis mass between
  axle and caster (a centre of mass over the axle tips the chassis back), kept low.

  Facts the code reads from the compiled model, never from constants:
    wheel radius  = size of geom `left_wheel_collision` (a sphere: one floor contact)
    track width   = distance between bodies `left_wheel` and `right_wheel`
    wheel limits  = ctrlrange of actuators `left_motor` and `right_motor` [rad/s]
    footprint     = radius of geom `bumper`, the only geom that touches walls and obstacles
                    (collision bit 2); wheels, chassis and caster touch only the floor (bit 1)
-->
<mujoco model="diffdrive">
  <compiler angle="radian" autolimits="true"/>

  <!-- Elliptic cones with a high impratio settle the wheel contacts within ~0.1 s of a
       command change (pyramidal cones overshoot the yaw rate for ~0.5 s). -->
  <option timestep="0.005" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <default>
    <default class="diffdrive">
      <geom contype="1" conaffinity="1" friction="1.0 0.005 0.0001"/>
      <default class="visual">
        <geom group="2" contype="0" conaffinity="0" density="0"/>
      </default>
      <default class="collision">
        <geom group="3"/>
      </default>
      <default class="wheel">
        <!-- Armature: the reflected inertia of a geared motor. It also keeps the velocity
             servo well damped at a 5 ms step (with 0.0005 it rings). -->
        <joint type="hinge" axis="0 1 0" armature="0.005"/>
        <default class="wheel_visual">
          <geom type="cylinder" size="0.033 0.01" zaxis="0 1 0" group="2" contype="0"
            conaffinity="0" density="0" material="tyre"/>
        </default>
        <default class="wheel_collision">
          <geom type="sphere" size="0.033" group="3" mass="0.05"/>
        </default>
      </default>
      <default class="caster">
        <!-- An ideal ball caster: one frictionless point of support (priority makes its
             condim 1 win over the floor's 3, else it would drag). -->
        <geom type="sphere" size="0.015" group="3" condim="1" priority="1" mass="0.02"/>
      </default>
      <default class="motor">
        <!-- Servo gain kv [N·m·s/rad]: wheel-speed time constant ~60 ms, so a command is
             reached within a few % by the end of a 0.5 s control step. ctrlrange [rad/s]
             covers v = 1 m/s with ω = 1 rad/s; torque limited to 1 N·m a wheel. -->
        <velocity kv="0.1" ctrlrange="-35 35" forcerange="-0.7 0.7"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="shell" rgba="0.15 0.35 0.75 1"/>
    <material name="deck" rgba="0.9 0.9 0.92 1"/>
    <material name="tyre" rgba="0.08 0.08 0.08 1"/>
    <material name="hub" rgba="0.7 0.7 0.7 1"/>
    <material name="marker" rgba="1 0.55 0.05 1"/>
  </asset>

  <worldbody>
    <body name="base" childclass="diffdrive" pos="0 0 0.033">
      <freejoint name="base"/>
      <camera name="follow" mode="trackcom" pos="-0.9 -1.2 1.6" xyaxes="0.8 -0.6 0 0.45 0.6 0.66"/>
      <site name="base" pos="0 0 0" size="0.005" group="4"/>
      <!-- Chassis: 1 kg, low, its centre 30 mm behind the axle, towards the caster. -->
      <geom name="chassis_visual" class="visual" type="box" size="0.055 0.045 0.018"
        pos="-0.02 0 0.003" material="shell"/>
      <geom name="deck_visual" class="visual" type="box" size="0.05 0.04 0.003"
        pos="-0.02 0 0.024" material="deck"/>
      <geom name="heading_visual" class="visual" type="box" size="0.012 0.008 0.004"
        pos="0.015 0 0.025" material="marker"/>
      <geom name="chassis_collision" class="collision" type="box" size="0.055 0.045 0.018"
        pos="-0.02 0 0.003" mass="1.0"/>
      <geom name="caster_collision" class="caster" pos="-0.07 0 -0.018"/>
      <!-- The bumper: the only geom that meets the arena (conaffinity bit 2, that of the
           walls and obstacles; contype 0, so it never touches the floor). A massless
           upright cylinder about the tracked point, covering wheels, chassis and caster,
           so the footprint circle of the clearance figures is the shape that collides. -->
      <geom name="bumper" class="collision" type="cylinder" size="0.1 0.02" pos="0 0 0.003"
        contype="0" conaffinity="2" mass="0"/>
      <geom name="caster_visual" class="visual" type="sphere" size="0.015"
        pos="-0.07 0 -0.018" material="hub"/>
      <body name="left_wheel" childclass="wheel" pos="0 0.065 0">
        <joint name="left_wheel"/>
        <geom name="left_wheel_visual" class="wheel_visual"/>
        <geom name="left_hub_visual" class="visual" type="cylinder" size="0.012 0.0105"
          zaxis="0 1 0" material="hub"/>
        <geom name="left_wheel_collision" class="wheel_collision"/>
      </body>
      <body name="right_wheel" childclass="wheel" pos="0 -0.065 0">
        <joint name="right_wheel"/>
        <geom name="right_wheel_visual" class="wheel_visual"/>
        <geom name="right_hub_visual" class="visual" type="cylinder" size="0.012 0.0105"
          zaxis="0 1 0" material="hub"/>
        <geom name="right_wheel_collision" class="wheel_collision"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="left_motor" class="motor" joint="left_wheel"/>
    <velocity name="right_motor" class="motor" joint="right_wheel"/>
  </actuator>

  <sensor>
    <framepos name="base_pos" objtype="site" objname="base"/>
    <framequat name="base_quat" objtype="site" objname="base"/>
    <jointvel name="left_wheel_vel" joint="left_wheel"/>
    <jointvel name="right_wheel_vel" joint="right_wheel"/>
  </sensor>
</mujoco>
