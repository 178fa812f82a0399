<!-- Differential-drive robot: two driven wheels that roll on the floor with friction and
     a frictionless caster, so it cannot move sideways by physics, not by a kinematic
     shortcut. Its root is planar (x, y, yaw) plus a vertical slide z, so gravity presses
     the wheels onto the floor; it cannot pitch or roll. Actions are the two wheel speed
     commands in [-1, 1]; 1 is 13.3 rad/s, i.e. 0.4 m/s at the rim of a 0.03 m wheel. -->
<mujoco model="diffdrive">
  <custom>
    <numeric name="radius" data="0.06"/>
    <!-- observe the heading: the env appends cos(yaw), sin(yaw) to the observation -->
    <numeric name="observe_heading" data="1"/>
    <!-- top speed at full command (rim speed of the wheel); the env bounds velocity with it -->
    <numeric name="top_speed" data="0.4"/>
  </custom>
  <default>
    <default class="wheel">
      <!-- contype/conaffinity bit 4 (value 4): this geom touches the floor -->
      <geom type="cylinder" size="0.03 0.008" contype="5" conaffinity="5" condim="3"
            friction="1.2 0.01 0.001" mass="0.1" rgba="0.15 0.15 0.15 1"/>
      <joint type="hinge" axis="0 1 0" damping="0.001" armature="0.0005"/>
    </default>
  </default>
  <worldbody>
    <body name="base">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1" damping="0.001"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <!-- the hull: contacts with robots, walls and obstacles (not the floor) -->
      <geom name="hull" type="sphere" size="0.06" mass="0.7" rgba="0.25 0.6 0.35 1"/>
      <site name="heading" pos="0.045 0 0.04" size="0.012" rgba="1 1 1 1"/>
      <body name="wheel_left" pos="0 0.045 -0.02">
        <joint name="left" class="wheel"/>
        <geom name="wheel_left" class="wheel" quat="0.7071068 0.7071068 0 0"/>
      </body>
      <body name="wheel_right" pos="0 -0.045 -0.02">
        <joint name="right" class="wheel"/>
        <geom name="wheel_right" class="wheel" quat="0.7071068 0.7071068 0 0"/>
      </body>
      <!-- a frictionless caster ball ahead of the axle keeps the chassis level -->
      <geom name="caster" type="sphere" size="0.015" pos="0.035 0 -0.035" mass="0.1"
            contype="5" conaffinity="5" condim="1" priority="1" rgba="0.6 0.6 0.6 1"/>
    </body>
  </worldbody>
  <actuator>
    <!-- velocity servos: ctrl 1 asks for 1 / 0.075 = 13.3 rad/s -->
    <velocity name="left" joint="left" gear="0.075" kv="5" ctrlrange="-1 1" ctrllimited="true"/>
    <velocity name="right" joint="right" gear="0.075" kv="5" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
