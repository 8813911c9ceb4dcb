<mujoco model="finger_plant">
  <!-- The finger as it "really" is: models/finger.xml is its nominal model (from CAD), and this plant
       differs from it in stated ways, each commented where it is set:
       - every joint's stiffness K, damping B and armature J, and every coupling's k_ij and b_ij, 10-30 % off;
       - dry friction at every joint (frictionloss), which the nominal model lacks;
       - slack in the flexor and extensor tendons: a spring deadband, no passive force within the band and
         an elastic stretch beyond it, a force the nominal model lacks;
       - a tendon transmission efficiency below 1: each motor's gear is scaled by 0.75 (flexor, extensor)
         or 0.8 (abductor, adductor), so the tendons carry less than the commanded tension.
       The geometry, the DIP-PIP equality q_dip = 0.7 q_pip and the control ranges are the nominal ones. -->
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
      <!-- nominal K 1.5, B 0.07, J 0.008: K -16 %, B +24 %, J +15 %; friction 0.004 N m -->
      <joint axis="0 1 0" stiffness="1.26" damping="0.087" armature="0.0092" frictionloss="0.004" range="-0.35 0.35"/>
    </default>
    <default class="mcp">
      <!-- nominal K 1.8, B 0.09, J 0.012: K +20 %, B -20 %, J +20 %; friction 0.006 N m -->
      <joint axis="1 0 0" stiffness="2.16" damping="0.072" armature="0.0144" frictionloss="0.006" range="-0.5 1.6"/>
    </default>
    <default class="pip">
      <!-- nominal K 1.1, B 0.05, J 0.006: K -20 %, B +28 %, J -15 %; friction 0.004 N m -->
      <joint axis="1 0 0" stiffness="0.88" damping="0.064" armature="0.0051" frictionloss="0.004" range="-0.45 1.9"/>
    </default>
    <default class="dip">
      <!-- nominal K 0.7, B 0.05, J 0.002: K +20 %, B -20 %, J +25 %; friction 0.002 N m -->
      <joint axis="1 0 0" stiffness="0.84" damping="0.04" armature="0.0025" frictionloss="0.002" range="-0.35 1.4"/>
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
    <!-- Slack: within 0.066-0.102 m (most of its travel) the flexor carries no passive force; beyond
         it stretches at 3000 N/m. The nominal flexor has no passive force at all. -->
    <spatial name="flexor" stiffness="3000" springlength="0.066 0.102">
      <site site="flexor_0"/>
      <site site="flexor_1"/>
      <site site="flexor_2"/>
      <site site="flexor_3"/>
      <site site="flexor_4"/>
      <site site="flexor_5"/>
    </spatial>
    <!-- Slack: the extensor likewise within 0.094-0.108 m, 3000 N/m beyond. -->
    <spatial name="extensor" stiffness="3000" springlength="0.094 0.108">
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
    <!-- nominal k 0.1, b 0.01: k +25 %, b -15 % -->
    <fixed name="couple_mcp_abd_mcp" class="coupling" stiffness="0.125" damping="0.0085">
      <joint joint="mcp_abd" coef="-1"/>
      <joint joint="mcp" coef="1"/>
    </fixed>
    <!-- nominal k 0.3, b 0.02: k -20 %, b +25 % -->
    <fixed name="couple_mcp_pip" class="coupling" stiffness="0.24" damping="0.025">
      <joint joint="mcp" coef="-1"/>
      <joint joint="pip" coef="1"/>
    </fixed>
    <!-- nominal k 0.2, b 0.01: k +15 %, b +20 % -->
    <fixed name="couple_pip_dip" class="coupling" stiffness="0.23" damping="0.012">
      <joint joint="pip" coef="-1"/>
      <joint joint="dip" coef="1"/>
    </fixed>
  </tendon>
  <equality>
    <joint name="dip_pip" joint1="dip" joint2="pip" polycoef="0 0.7 0 0 0"/>
  </equality>
  <actuator>
    <!-- Transmission efficiency: the tendons carry 0.75 (flexor, extensor) and 0.8 (abductor, adductor)
         of the commanded tension (nominal gear -1). -->
    <motor name="flexor" tendon="flexor" gear="-0.75" ctrlrange="0 160"/>
    <motor name="extensor" tendon="extensor" gear="-0.75" ctrlrange="0 50"/>
    <motor name="abductor" tendon="abductor" gear="-0.8" ctrlrange="0 28"/>
    <motor name="adductor" tendon="adductor" gear="-0.8" ctrlrange="0 28"/>
  </actuator>
</mujoco>
