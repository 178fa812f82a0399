<!-- Heavier square robot: a 0.08 m box of 2 kg with the holonomic drive of the disc.
     Full force 2 N against damping 5 N s/m gives the same top speed, 0.4 m/s per axis,
     but twice the momentum in a collision. Its footprint radius encloses the square's
     corners (0.04 * sqrt(2) = 0.0566). -->
<mujoco model="square">
  <custom>
    <numeric name="radius" data="0.0566"/>
  </custom>
  <worldbody>
    <body name="base">
      <joint name="x" type="slide" axis="1 0 0" damping="5"/>
      <joint name="y" type="slide" axis="0 1 0" damping="5"/>
      <joint name="yaw" type="hinge" axis="0 0 1" damping="0.02"/>
      <geom name="hull" type="box" size="0.04 0.04 0.04" mass="2" rgba="0.85 0.55 0.15 1"
            friction="0.3 0.005 0.0001"/>
      <site name="heading" pos="0.03 0 0.045" size="0.012" rgba="1 1 1 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x" gear="2" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="fy" joint="y" gear="2" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
