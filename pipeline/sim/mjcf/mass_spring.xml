<mujoco model="mass_spring">
  <!-- The HNN paper's ideal mass-spring (Greydanus et al. 2019, task 1): H = q^2 + p^2, i.e.
       J q'' + K q = tau_ext with J = 0.5 and K = 2 (H = p^2 / (2 J) + K q^2 / 2), no damping.
       Period 2 pi sqrt(J / K) = pi s. J is carried by the joint's armature, as in joint.xml. No gravity. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 0">
    <flag energy="enable" contact="disable"/>
  </option>
  <worldbody>
    <light name="key" pos="0 -1 1" dir="0 1 -1"/>
    <geom name="base" type="cylinder" fromto="0 -0.03 0 0 0.03 0" size="0.02" contype="0" conaffinity="0" rgba="0.5 0.5 0.5 1"/>
    <body name="link">
      <joint name="hinge" type="hinge" axis="0 1 0" armature="0.5" stiffness="2"/>
      <inertial pos="0 0 0" mass="1e-6" diaginertia="1e-9 1e-9 1e-9"/>
      <geom name="link" type="capsule" fromto="0 0 0 0 0 0.2" size="0.012" contype="0" conaffinity="0" mass="0" rgba="0.66 0.76 0.90 1"/>
      <site name="tip" pos="0 0 0.2" size="0.005" rgba="1 1 0 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge" ctrlrange="-2 2" ctrllimited="true"/>
  </actuator>
</mujoco>
