<!-- A 3-link planar arm moving in the horizontal plane (hinges about z, so gravity
     exerts no torque). Link lengths 0.40, 0.35, 0.25 m. Position limits are in the
     joint ranges; velocity and acceleration limits live in envs/robots.py. -->
<mujoco model="planar_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <default>
    <joint type="hinge" axis="0 0 1" damping="0"/>
    <geom type="capsule" size="0.025" rgba="0.2 0.4 0.8 1"/>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" size="1.5 1.5 0.05" rgba="0.85 0.85 0.85 1" contype="0" conaffinity="0"/>
    <geom name="base" type="cylinder" size="0.06 0.05" pos="0 0 0.05" rgba="0.3 0.3 0.3 1"/>
    <body name="link1" pos="0 0 0.12">
      <joint name="joint1" range="-1.6 1.6"/>
      <geom name="link1" fromto="0 0 0 0.40 0 0"/>
      <body name="link2" pos="0.40 0 0">
        <joint name="joint2" range="-2.2 2.2"/>
        <geom name="link2" fromto="0 0 0 0.35 0 0"/>
        <body name="link3" pos="0.35 0 0">
          <joint name="joint3" range="-2.0 2.0"/>
          <geom name="link3" fromto="0 0 0 0.25 0 0" size="0.02"/>
          <site name="ee" pos="0.25 0 0" size="0.02" rgba="1 0.5 0 1"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
