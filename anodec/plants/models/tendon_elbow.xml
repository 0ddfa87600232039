<!-- A muscle-driven elbow for anodec's plant suite (MuJoCo MJCF).
     One hinge joint ("elbow"), one muscle actuator ("flexor") on a spatial
     tendon that wraps over a pulley on the joint. A passive joint spring and
     gravity act as the antagonist. The muscle can only pull, so the command
     range is one-sided (activation 0..1) and the joint angle range is
     one-sided too; activation dynamics, the muscle's force-length-velocity
     curves and the angle-dependent moment arm make it nonlinear. -->
<mujoco model="tendon_elbow">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 -9.81" integrator="implicitfast"/>
  <worldbody>
    <body name="upper" pos="0 0 0">
      <geom name="upper_bone" type="capsule" fromto="0 0 0.3 0 0 0.03" size="0.02" contype="0" conaffinity="0" mass="1"/>
      <site name="origin" pos="-0.04 0 0.25" size="0.005"/>
      <body name="forearm" pos="0 0 0">
        <joint name="elbow" type="hinge" axis="0 1 0" range="-0.2 1.7" damping="0.08" stiffness="0.6" springref="0" armature="0.002"/>
        <geom name="pulley" type="cylinder" fromto="0 -0.01 0 0 0.01 0" size="0.025" contype="0" conaffinity="0" mass="0.05"/>
        <geom name="forearm_bone" type="capsule" fromto="0 0 0 0 0 -0.25" size="0.015" contype="0" conaffinity="0" mass="0.3"/>
        <site name="insertion" pos="-0.02 0 -0.06" size="0.005"/>
        <site name="side" pos="-0.05 0 0" size="0.005"/>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="flexor_tendon" width="0.002">
      <site site="origin"/>
      <geom geom="pulley" sidesite="side"/>
      <site site="insertion"/>
    </spatial>
  </tendon>
  <actuator>
    <muscle name="flexor" tendon="flexor_tendon" ctrlrange="0 1" force="40" timeconst="0.02 0.06"/>
  </actuator>
</mujoco>
