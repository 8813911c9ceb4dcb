<mujoco model="finger">
  <!-- Tendon-driven index finger: MCP abduction, MCP/PIP/DIP flexion; q_dip = 0.7 q_pip. -->
  <compiler angle="radian" autolimits="true"/>
  <!-- RK4 at 1 ms: the ground truth should be far more accurate than any learner. -->
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag energy="enable" contact="disable"/>
  </option>
  <default>
    <!-- Visual capsules only: no contacts in these models. density ~ soft tissue + bone. -->
    <geom type="capsule" contype="0" conaffinity="0" density="1100" rgba="0.90 0.76 0.66 1"/>
    <site type="sphere" size="0.0015" rgba="0.20 0.40 0.90 1" group="3"/>
    <tendon width="0.001" rgba="0.80 0.20 0.20 1"/>
    <!-- Tendon motors: gear -1 makes ctrl the tendon tension (N); ctrlrange >= 0 lets it only pull. -->
    <motor gear="-1" ctrllimited="true"/>
    <equality solref="0.004 1" solimp="0.99 0.999 0.0001"/>
    <!-- Per-joint spring (N m/rad), damper (N m s/rad) and reflected inertia (kg m^2),
         within the paper's ranges (0.5-2.0, 0.05-0.5, 0.0005-0.02). -->
    <default class="abd">
      <joint axis="0 1 0" stiffness="1.5" damping="0.07" armature="0.008" range="-0.35 0.35"/>
    </default>
    <default class="mcp">
      <joint axis="1 0 0" stiffness="1.8" damping="0.09" armature="0.012" range="-0.5 1.6"/>
    </default>
    <default class="pip">
      <joint axis="1 0 0" stiffness="1.1" damping="0.05" armature="0.006" range="-0.45 1.9"/>
    </default>
    <default class="dip">
      <joint axis="1 0 0" stiffness="0.7" damping="0.05" armature="0.002" range="-0.35 1.4"/>
    </default>
    <!-- Neighbour couplings (paper eq. 4): fixed tendon L = q_j - q_i, rest length 0. -->
    <default class="coupling">
      <tendon springlength="0" rgba="0 0 0 0"/>
    </default>
  </default>
  <worldbody>
    <light name="key" pos="0 -0.3 0.4" dir="0 1 -1"/>
    <body name="base" pos="0 0 0">
      <geom name="base" fromto="0 0 -0.05 0 0 -0.012" size="0.01"/>
      <site name="flexor_0" pos="0 -0.012 -0.02"/>
      <site name="extensor_0" pos="0 0.01 -0.02"/>
      <site name="abductor_0" pos="0.012 0 -0.02"/>
      <site name="adductor_0" pos="-0.012 0 -0.02"/>
      <body name="proximal">
        <joint name="mcp_abd" class="abd"/>
        <joint name="mcp" class="mcp"/>
        <geom name="proximal" fromto="0 0 0 0 0 0.045" size="0.009"/>
        <site name="flexor_1" pos="0 -0.012 0.01"/>
        <site name="extensor_1" pos="0 0.01 0.01"/>
        <site name="flexor_2" pos="0 -0.009 0.037"/>
        <site name="extensor_2" pos="0 0.004 0.037"/>
        <site name="abductor_1" pos="0.012 0 0.01"/>
        <site name="adductor_1" pos="-0.012 0 0.01"/>
        <body name="middle" pos="0 0 0.045">
          <joint name="pip" class="pip"/>
          <geom name="middle" fromto="0 0 0 0 0 0.025" size="0.008"/>
          <site name="flexor_3" pos="0 -0.009 0.006"/>
          <site name="extensor_3" pos="0 0.004 0.006"/>
          <site name="flexor_4" pos="0 -0.006 0.019"/>
          <site name="extensor_4" pos="0 0.003 0.019"/>
          <body name="distal" pos="0 0 0.025">
            <joint name="dip" class="dip"/>
            <geom name="distal" fromto="0 0 0 0 0 0.013" size="0.007"/>
            <site name="flexor_5" pos="0 -0.006 0.008"/>
            <site name="extensor_5" pos="0 0.003 0.008"/>
            <site name="tip" pos="0 0 0.02" rgba="1 1 0 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="flexor">
      <site site="flexor_0"/>
      <site site="flexor_1"/>
      <site site="flexor_2"/>
      <site site="flexor_3"/>
      <site site="flexor_4"/>
      <site site="flexor_5"/>
    </spatial>
    <spatial name="extensor">
      <site site="extensor_0"/>
      <site site="extensor_1"/>
      <site site="extensor_2"/>
      <site site="extensor_3"/>
      <site site="extensor_4"/>
      <site site="extensor_5"/>
    </spatial>
    <spatial name="abductor">
      <site site="abductor_0"/>
      <site site="abductor_1"/>
    </spatial>
    <spatial name="adductor">
      <site site="adductor_0"/>
      <site site="adductor_1"/>
    </spatial>
    <fixed name="couple_mcp_abd_mcp" class="coupling" stiffness="0.1" damping="0.01">
      <joint joint="mcp_abd" coef="-1"/>
      <joint joint="mcp" coef="1"/>
    </fixed>
    <fixed name="couple_mcp_pip" class="coupling" stiffness="0.3" damping="0.02">
      <joint joint="mcp" coef="-1"/>
      <joint joint="pip" coef="1"/>
    </fixed>
    <fixed name="couple_pip_dip" class="coupling" stiffness="0.2" damping="0.01">
      <joint joint="pip" coef="-1"/>
      <joint joint="dip" coef="1"/>
    </fixed>
  </tendon>
  <equality>
    <joint name="dip_pip" joint1="dip" joint2="pip" polycoef="0 0.7 0 0 0"/>
  </equality>
  <actuator>
    <motor name="flexor" tendon="flexor" ctrlrange="0 160"/>
    <motor name="extensor" tendon="extensor" ctrlrange="0 50"/>
    <motor name="abductor" tendon="abductor" ctrlrange="0 28"/>
    <motor name="adductor" tendon="adductor" ctrlrange="0 28"/>
  </actuator>
</mujoco>
