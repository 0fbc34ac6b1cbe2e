<!-- The paper's single joint (Sec. IV-A): one hinge about the vertical axis, so that
     gravity exerts no torque; q in [-2, 2] rad. The link's tip is the end effector. -->
<mujoco model="single_joint">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" size="1.5 1.5 0.05" rgba="0.85 0.85 0.85 1" contype="0" conaffinity="0"/>
    <geom name="base" type="cylinder" size="0.06 0.05" pos="0 0 0.05" rgba="0.3 0.3 0.3 1"/>
    <body name="link" pos="0 0 0.12">
      <joint name="joint" type="hinge" axis="0 0 1" range="-2 2" damping="0"/>
      <geom name="link" type="capsule" fromto="0 0 0 0.5 0 0" size="0.03" rgba="0.2 0.4 0.8 1"/>
      <site name="ee" pos="0.5 0 0" size="0.02" rgba="1 0.5 0 1"/>
    </body>
  </worldbody>
</mujoco>
