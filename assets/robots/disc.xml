<!-- Holonomic disc robot: radius 0.05 m, mass 1 kg, floating in the plane.
     Full force (1 N) against the joint damping of 2.5 N s/m gives a terminal
     speed of 1 / 2.5 = 0.4 m/s per axis, as in VMAS. See README.md for the
     contract every robot file follows. -->
<mujoco model="disc">
  <custom>
    <!-- footprint radius: the scene spaces spawns and casts lidar with it -->
    <numeric name="radius" data="0.05"/>
  </custom>
  <worldbody>
    <body name="base">
      <joint name="x" type="slide" axis="1 0 0" damping="2.5"/>
      <joint name="y" type="slide" axis="0 1 0" damping="2.5"/>
      <joint name="yaw" type="hinge" axis="0 0 1" damping="0.01"/>
      <!-- a sphere: all robots share one height, so sphere contacts are the
           disc's planar contacts, and sphere-sphere/sphere-box are analytic -->
      <geom name="hull" type="sphere" size="0.05" mass="1" rgba="0.2 0.45 0.9 1"
            friction="0.3 0.005 0.0001"/>
      <site name="heading" pos="0.035 0 0.03" size="0.012" rgba="1 1 1 1"/>
    </body>
  </worldbody>
  <actuator>
    <!-- world-frame forces along the slide joints -->
    <motor name="fx" joint="x" gear="1" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="fy" joint="y" gear="1" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
