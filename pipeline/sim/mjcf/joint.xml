<mujoco model="joint">
  <!-- The paper's single rotational spring-mass-damper (section II-A, eq. 1):
       J q'' + B q' + K q = tau_ext, J = 0.523 kg m^2, B = 0.847 N m s/rad, K = 1.294 N m/rad.
       J is carried by the joint's armature; the link is a massless-looking visual rod with a
       negligible explicit inertia (1e-9 kg m^2), so M = J to nine digits. No gravity. -->
  <compiler angle="radian" autolimits="true"/>
  <!-- RK4 at 1 ms matches the closed-form damped oscillator to ~1e-12 rad. -->
  <option timestep="0.001" integrator="RK4" gravity="0 0 0">
    <flag energy="enable" contact="disable"/>
  </option>
  <worldbody>
    <light name="key" pos="0 -1 1" dir="0 1 -1"/>
    <geom name="base" type="cylinder" fromto="0 -0.03 0 0 0.03 0" size="0.02" contype="0" conaffinity="0" rgba="0.5 0.5 0.5 1"/>
    <body name="link">
      <joint name="hinge" type="hinge" axis="0 1 0" armature="0.523" damping="0.847" stiffness="1.294"/>
      <inertial pos="0 0 0" mass="1e-6" diaginertia="1e-9 1e-9 1e-9"/>
      <geom name="link" type="capsule" fromto="0 0 0 0 0 0.2" size="0.012" contype="0" conaffinity="0" mass="0" rgba="0.90 0.76 0.66 1"/>
      <site name="tip" pos="0 0 0.2" size="0.005" rgba="1 1 0 1"/>
    </body>
  </worldbody>
  <actuator>
    <!-- tau_ext (N m). The paper gives no actuator limit; 2 N m holds the joint up to 1.55 rad against K. -->
    <motor name="torque" joint="hinge" ctrlrange="-2 2" ctrllimited="true"/>
  </actuator>
</mujoco>
