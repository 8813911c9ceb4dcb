<mujoco model="hand">
  <!-- Five tendon-driven fingers on a fixed palm. Index..little share the finger classes;
       the thumb has CMC abduction/flexion, MCP and IP flexion. Inter-finger couplings:
       middle-ring and ring-little MCP (juncturae tendinum). -->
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
    <default class="thumb_cmc_abd">
      <joint axis="0 1 0" stiffness="1.2" damping="0.07" armature="0.010" range="-0.5 0.6"/>
    </default>
    <default class="thumb_cmc">
      <joint axis="1 0 0" stiffness="1.6" damping="0.09" armature="0.014" range="-0.5 1.1"/>
    </default>
    <default class="thumb_mcp">
      <joint axis="1 0 0" stiffness="1.0" damping="0.06" armature="0.006" range="-0.4 1.3"/>
    </default>
    <default class="thumb_ip">
      <joint axis="1 0 0" stiffness="0.6" damping="0.05" armature="0.002" range="-0.5 1.5"/>
    </default>
    <!-- Neighbour couplings (paper eq. 4): fixed tendon L = q_j - q_i, rest length 0. -->
    <default class="coupling">
      <tendon springlength="0" rgba="0 0 0 0"/>
    </default>
  </default>
  <worldbody>
    <light name="key" pos="0 -0.4 0.5" dir="0 1 -1"/>
    <body name="palm">
      <geom name="palm" type="box" pos="0 0 0.035" size="0.044 0.012 0.045"/>
      <body name="thumb_base" pos="-0.045 -0.012 0.025" quat="0.9 0.3 -0.3 0.1">
        <geom name="thumb_base" fromto="0 0 -0.05 0 0 -0.012" size="0.0115"/>
        <site name="thumb_flexor_0" pos="0 -0.012 -0.02"/>
        <site name="thumb_extensor_0" pos="0 0.01 -0.02"/>
        <site name="thumb_abductor_0" pos="0.012 0 -0.02"/>
        <site name="thumb_adductor_0" pos="-0.012 0 -0.02"/>
        <body name="thumb_metacarpal">
          <joint name="thumb_cmc_abd" class="thumb_cmc_abd"/>
          <joint name="thumb_cmc" class="thumb_cmc"/>
          <geom name="thumb_metacarpal" fromto="0 0 0 0 0 0.046" size="0.0105"/>
          <site name="thumb_flexor_1" pos="0 -0.012 0.01"/>
          <site name="thumb_extensor_1" pos="0 0.01 0.01"/>
          <site name="thumb_flexor_2" pos="0 -0.009 0.038"/>
          <site name="thumb_extensor_2" pos="0 0.004 0.038"/>
          <site name="thumb_abductor_1" pos="0.012 0 0.01"/>
          <site name="thumb_adductor_1" pos="-0.012 0 0.01"/>
          <body name="thumb_proximal" pos="0 0 0.046">
            <joint name="thumb_mcp" class="thumb_mcp"/>
            <geom name="thumb_proximal" fromto="0 0 0 0 0 0.032" size="0.0095"/>
            <site name="thumb_flexor_3" pos="0 -0.009 0.006"/>
            <site name="thumb_extensor_3" pos="0 0.004 0.006"/>
            <site name="thumb_flexor_4" pos="0 -0.006 0.026"/>
            <site name="thumb_extensor_4" pos="0 0.003 0.026"/>
            <body name="thumb_distal" pos="0 0 0.032">
              <joint name="thumb_ip" class="thumb_ip"/>
              <geom name="thumb_distal" fromto="0 0 0 0 0 0.0175" size="0.0085"/>
              <site name="thumb_flexor_5" pos="0 -0.006 0.008"/>
              <site name="thumb_extensor_5" pos="0 0.003 0.008"/>
              <site name="thumb_tip" pos="0 0 0.026" rgba="1 1 0 1"/>
            </body>
          </body>
        </body>
      </body>
      <body name="index_base" pos="-0.033 0 0.085">
        <geom name="index_base" fromto="0 0 -0.05 0 0 -0.012" size="0.01"/>
        <site name="index_flexor_0" pos="0 -0.012 -0.02"/>
        <site name="index_extensor_0" pos="0 0.01 -0.02"/>
        <site name="index_abductor_0" pos="0.012 0 -0.02"/>
        <site name="index_adductor_0" pos="-0.012 0 -0.02"/>
        <body name="index_proximal">
          <joint name="index_mcp_abd" class="abd"/>
          <joint name="index_mcp" class="mcp"/>
          <geom name="index_proximal" fromto="0 0 0 0 0 0.045" size="0.009"/>
          <site name="index_flexor_1" pos="0 -0.012 0.01"/>
          <site name="index_extensor_1" pos="0 0.01 0.01"/>
          <site name="index_flexor_2" pos="0 -0.009 0.037"/>
          <site name="index_extensor_2" pos="0 0.004 0.037"/>
          <site name="index_abductor_1" pos="0.012 0 0.01"/>
          <site name="index_adductor_1" pos="-0.012 0 0.01"/>
          <body name="index_middle" pos="0 0 0.045">
            <joint name="index_pip" class="pip"/>
            <geom name="index_middle" fromto="0 0 0 0 0 0.025" size="0.008"/>
            <site name="index_flexor_3" pos="0 -0.009 0.006"/>
            <site name="index_extensor_3" pos="0 0.004 0.006"/>
            <site name="index_flexor_4" pos="0 -0.006 0.019"/>
            <site name="index_extensor_4" pos="0 0.003 0.019"/>
            <body name="index_distal" pos="0 0 0.025">
              <joint name="index_dip" class="dip"/>
              <geom name="index_distal" fromto="0 0 0 0 0 0.013" size="0.007"/>
              <site name="index_flexor_5" pos="0 -0.006 0.008"/>
              <site name="index_extensor_5" pos="0 0.003 0.008"/>
              <site name="index_tip" pos="0 0 0.02" rgba="1 1 0 1"/>
            </body>
          </body>
        </body>
      </body>
      <body name="middle_base" pos="-0.011 0 0.09">
        <geom name="middle_base" fromto="0 0 -0.05 0 0 -0.012" size="0.0102"/>
        <site name="middle_flexor_0" pos="0 -0.012 -0.02"/>
        <site name="middle_extensor_0" pos="0 0.01 -0.02"/>
        <site name="middle_abductor_0" pos="0.012 0 -0.02"/>
        <site name="middle_adductor_0" pos="-0.012 0 -0.02"/>
        <body name="middle_proximal">
          <joint name="middle_mcp_abd" class="abd"/>
          <joint name="middle_mcp" class="mcp"/>
          <geom name="middle_proximal" fromto="0 0 0 0 0 0.05" size="0.0092"/>
          <site name="middle_flexor_1" pos="0 -0.012 0.01"/>
          <site name="middle_extensor_1" pos="0 0.01 0.01"/>
          <site name="middle_flexor_2" pos="0 -0.009 0.042"/>
          <site name="middle_extensor_2" pos="0 0.004 0.042"/>
          <site name="middle_abductor_1" pos="0.012 0 0.01"/>
          <site name="middle_adductor_1" pos="-0.012 0 0.01"/>
          <body name="middle_middle" pos="0 0 0.05">
            <joint name="middle_pip" class="pip"/>
            <geom name="middle_middle" fromto="0 0 0 0 0 0.03" size="0.0082"/>
            <site name="middle_flexor_3" pos="0 -0.009 0.006"/>
            <site name="middle_extensor_3" pos="0 0.004 0.006"/>
            <site name="middle_flexor_4" pos="0 -0.006 0.024"/>
            <site name="middle_extensor_4" pos="0 0.003 0.024"/>
            <body name="middle_distal" pos="0 0 0.03">
              <joint name="middle_dip" class="dip"/>
              <geom name="middle_distal" fromto="0 0 0 0 0 0.0148" size="0.0072"/>
              <site name="middle_flexor_5" pos="0 -0.006 0.008"/>
              <site name="middle_extensor_5" pos="0 0.003 0.008"/>
              <site name="middle_tip" pos="0 0 0.022" rgba="1 1 0 1"/>
            </body>
          </body>
        </body>
      </body>
      <body name="ring_base" pos="0.011 0 0.087">
        <geom name="ring_base" fromto="0 0 -0.05 0 0 -0.012" size="0.0098"/>
        <site name="ring_flexor_0" pos="0 -0.012 -0.02"/>
        <site name="ring_extensor_0" pos="0 0.01 -0.02"/>
        <site name="ring_abductor_0" pos="0.012 0 -0.02"/>
        <site name="ring_adductor_0" pos="-0.012 0 -0.02"/>
        <body name="ring_proximal">
          <joint name="ring_mcp_abd" class="abd"/>
          <joint name="ring_mcp" class="mcp"/>
          <geom name="ring_proximal" fromto="0 0 0 0 0 0.047" size="0.0088"/>
          <site name="ring_flexor_1" pos="0 -0.012 0.01"/>
          <site name="ring_extensor_1" pos="0 0.01 0.01"/>
          <site name="ring_flexor_2" pos="0 -0.009 0.039"/>
          <site name="ring_extensor_2" pos="0 0.004 0.039"/>
          <site name="ring_abductor_1" pos="0.012 0 0.01"/>
          <site name="ring_adductor_1" pos="-0.012 0 0.01"/>
          <body name="ring_middle" pos="0 0 0.047">
            <joint name="ring_pip" class="pip"/>
            <geom name="ring_middle" fromto="0 0 0 0 0 0.028" size="0.0078"/>
            <site name="ring_flexor_3" pos="0 -0.009 0.006"/>
            <site name="ring_extensor_3" pos="0 0.004 0.006"/>
            <site name="ring_flexor_4" pos="0 -0.006 0.022"/>
            <site name="ring_extensor_4" pos="0 0.003 0.022"/>
            <body name="ring_distal" pos="0 0 0.028">
              <joint name="ring_dip" class="dip"/>
              <geom name="ring_distal" fromto="0 0 0 0 0 0.0142" size="0.0068"/>
              <site name="ring_flexor_5" pos="0 -0.006 0.008"/>
              <site name="ring_extensor_5" pos="0 0.003 0.008"/>
              <site name="ring_tip" pos="0 0 0.021" rgba="1 1 0 1"/>
            </body>
          </body>
        </body>
      </body>
      <body name="little_base" pos="0.033 0 0.078">
        <geom name="little_base" fromto="0 0 -0.05 0 0 -0.012" size="0.0088"/>
        <site name="little_flexor_0" pos="0 -0.012 -0.02"/>
        <site name="little_extensor_0" pos="0 0.01 -0.02"/>
        <site name="little_abductor_0" pos="0.012 0 -0.02"/>
        <site name="little_adductor_0" pos="-0.012 0 -0.02"/>
        <body name="little_proximal">
          <joint name="little_mcp_abd" class="abd"/>
          <joint name="little_mcp" class="mcp"/>
          <geom name="little_proximal" fromto="0 0 0 0 0 0.036" size="0.0078"/>
          <site name="little_flexor_1" pos="0 -0.012 0.01"/>
          <site name="little_extensor_1" pos="0 0.01 0.01"/>
          <site name="little_flexor_2" pos="0 -0.009 0.028"/>
          <site name="little_extensor_2" pos="0 0.004 0.028"/>
          <site name="little_abductor_1" pos="0.012 0 0.01"/>
          <site name="little_adductor_1" pos="-0.012 0 0.01"/>
          <body name="little_middle" pos="0 0 0.036">
            <joint name="little_pip" class="pip"/>
            <geom name="little_middle" fromto="0 0 0 0 0 0.02" size="0.007"/>
            <site name="little_flexor_3" pos="0 -0.009 0.006"/>
            <site name="little_extensor_3" pos="0 0.004 0.006"/>
            <site name="little_flexor_4" pos="0 -0.006 0.014"/>
            <site name="little_extensor_4" pos="0 0.003 0.014"/>
            <body name="little_distal" pos="0 0 0.02">
              <joint name="little_dip" class="dip"/>
              <geom name="little_distal" fromto="0 0 0 0 0 0.0118" size="0.0062"/>
              <site name="little_flexor_5" pos="0 -0.006 0.008"/>
              <site name="little_extensor_5" pos="0 0.003 0.008"/>
              <site name="little_tip" pos="0 0 0.018" rgba="1 1 0 1"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="thumb_flexor">
      <site site="thumb_flexor_0"/>
      <site site="thumb_flexor_1"/>
      <site site="thumb_flexor_2"/>
      <site site="thumb_flexor_3"/>
      <site site="thumb_flexor_4"/>
      <site site="thumb_flexor_5"/>
    </spatial>
    <spatial name="thumb_extensor">
      <site site="thumb_extensor_0"/>
      <site site="thumb_extensor_1"/>
      <site site="thumb_extensor_2"/>
      <site site="thumb_extensor_3"/>
      <site site="thumb_extensor_4"/>
      <site site="thumb_extensor_5"/>
    </spatial>
    <spatial name="thumb_abductor">
      <site site="thumb_abductor_0"/>
      <site site="thumb_abductor_1"/>
    </spatial>
    <spatial name="thumb_adductor">
      <site site="thumb_adductor_0"/>
      <site site="thumb_adductor_1"/>
    </spatial>
    <fixed name="thumb_couple_cmc_abd_cmc" class="coupling" stiffness="0.1" damping="0.01">
      <joint joint="thumb_cmc_abd" coef="-1"/>
      <joint joint="thumb_cmc" coef="1"/>
    </fixed>
    <fixed name="thumb_couple_cmc_mcp" class="coupling" stiffness="0.2" damping="0.015">
      <joint joint="thumb_cmc" coef="-1"/>
      <joint joint="thumb_mcp" coef="1"/>
    </fixed>
    <fixed name="thumb_couple_mcp_ip" class="coupling" stiffness="0.15" damping="0.01">
      <joint joint="thumb_mcp" coef="-1"/>
      <joint joint="thumb_ip" coef="1"/>
    </fixed>
    <spatial name="index_flexor">
      <site site="index_flexor_0"/>
      <site site="index_flexor_1"/>
      <site site="index_flexor_2"/>
      <site site="index_flexor_3"/>
      <site site="index_flexor_4"/>
      <site site="index_flexor_5"/>
    </spatial>
    <spatial name="index_extensor">
      <site site="index_extensor_0"/>
      <site site="index_extensor_1"/>
      <site site="index_extensor_2"/>
      <site site="index_extensor_3"/>
      <site site="index_extensor_4"/>
      <site site="index_extensor_5"/>
    </spatial>
    <spatial name="index_abductor">
      <site site="index_abductor_0"/>
      <site site="index_abductor_1"/>
    </spatial>
    <spatial name="index_adductor">
      <site site="index_adductor_0"/>
      <site site="index_adductor_1"/>
    </spatial>
    <fixed name="index_couple_mcp_abd_mcp" class="coupling" stiffness="0.1" damping="0.01">
      <joint joint="index_mcp_abd" coef="-1"/>
      <joint joint="index_mcp" coef="1"/>
    </fixed>
    <fixed name="index_couple_mcp_pip" class="coupling" stiffness="0.3" damping="0.02">
      <joint joint="index_mcp" coef="-1"/>
      <joint joint="index_pip" coef="1"/>
    </fixed>
    <fixed name="index_couple_pip_dip" class="coupling" stiffness="0.2" damping="0.01">
      <joint joint="index_pip" coef="-1"/>
      <joint joint="index_dip" coef="1"/>
    </fixed>
    <spatial name="middle_flexor">
      <site site="middle_flexor_0"/>
      <site site="middle_flexor_1"/>
      <site site="middle_flexor_2"/>
      <site site="middle_flexor_3"/>
      <site site="middle_flexor_4"/>
      <site site="middle_flexor_5"/>
    </spatial>
    <spatial name="middle_extensor">
      <site site="middle_extensor_0"/>
      <site site="middle_extensor_1"/>
      <site site="middle_extensor_2"/>
      <site site="middle_extensor_3"/>
      <site site="middle_extensor_4"/>
      <site site="middle_extensor_5"/>
    </spatial>
    <spatial name="middle_abductor">
      <site site="middle_abductor_0"/>
      <site site="middle_abductor_1"/>
    </spatial>
    <spatial name="middle_adductor">
      <site site="middle_adductor_0"/>
      <site site="middle_adductor_1"/>
    </spatial>
    <fixed name="middle_couple_mcp_abd_mcp" class="coupling" stiffness="0.1" damping="0.01">
      <joint joint="middle_mcp_abd" coef="-1"/>
      <joint joint="middle_mcp" coef="1"/>
    </fixed>
    <fixed name="middle_couple_mcp_pip" class="coupling" stiffness="0.3" damping="0.02">
      <joint joint="middle_mcp" coef="-1"/>
      <joint joint="middle_pip" coef="1"/>
    </fixed>
    <fixed name="middle_couple_pip_dip" class="coupling" stiffness="0.2" damping="0.01">
      <joint joint="middle_pip" coef="-1"/>
      <joint joint="middle_dip" coef="1"/>
    </fixed>
    <spatial name="ring_flexor">
      <site site="ring_flexor_0"/>
      <site site="ring_flexor_1"/>
      <site site="ring_flexor_2"/>
      <site site="ring_flexor_3"/>
      <site site="ring_flexor_4"/>
      <site site="ring_flexor_5"/>
    </spatial>
    <spatial name="ring_extensor">
      <site site="ring_extensor_0"/>
      <site site="ring_extensor_1"/>
      <site site="ring_extensor_2"/>
      <site site="ring_extensor_3"/>
      <site site="ring_extensor_4"/>
      <site site="ring_extensor_5"/>
    </spatial>
    <spatial name="ring_abductor">
      <site site="ring_abductor_0"/>
      <site site="ring_abductor_1"/>
    </spatial>
    <spatial name="ring_adductor">
      <site site="ring_adductor_0"/>
      <site site="ring_adductor_1"/>
    </spatial>
    <fixed name="ring_couple_mcp_abd_mcp" class="coupling" stiffness="0.1" damping="0.01">
      <joint joint="ring_mcp_abd" coef="-1"/>
      <joint joint="ring_mcp" coef="1"/>
    </fixed>
    <fixed name="ring_couple_mcp_pip" class="coupling" stiffness="0.3" damping="0.02">
      <joint joint="ring_mcp" coef="-1"/>
      <joint joint="ring_pip" coef="1"/>
    </fixed>
    <fixed name="ring_couple_pip_dip" class="coupling" stiffness="0.2" damping="0.01">
      <joint joint="ring_pip" coef="-1"/>
      <joint joint="ring_dip" coef="1"/>
    </fixed>
    <spatial name="little_flexor">
      <site site="little_flexor_0"/>
      <site site="little_flexor_1"/>
      <site site="little_flexor_2"/>
      <site site="little_flexor_3"/>
      <site site="little_flexor_4"/>
      <site site="little_flexor_5"/>
    </spatial>
    <spatial name="little_extensor">
      <site site="little_extensor_0"/>
      <site site="little_extensor_1"/>
      <site site="little_extensor_2"/>
      <site site="little_extensor_3"/>
      <site site="little_extensor_4"/>
      <site site="little_extensor_5"/>
    </spatial>
    <spatial name="little_abductor">
      <site site="little_abductor_0"/>
      <site site="little_abductor_1"/>
    </spatial>
    <spatial name="little_adductor">
      <site site="little_adductor_0"/>
      <site site="little_adductor_1"/>
    </spatial>
    <fixed name="little_couple_mcp_abd_mcp" class="coupling" stiffness="0.1" damping="0.01">
      <joint joint="little_mcp_abd" coef="-1"/>
      <joint joint="little_mcp" coef="1"/>
    </fixed>
    <fixed name="little_couple_mcp_pip" class="coupling" stiffness="0.3" damping="0.02">
      <joint joint="little_mcp" coef="-1"/>
      <joint joint="little_pip" coef="1"/>
    </fixed>
    <fixed name="little_couple_pip_dip" class="coupling" stiffness="0.2" damping="0.01">
      <joint joint="little_pip" coef="-1"/>
      <joint joint="little_dip" coef="1"/>
    </fixed>
    <fixed name="couple_middle_ring" class="coupling" stiffness="0.15" damping="0.01">
      <joint joint="middle_mcp" coef="-1"/>
      <joint joint="ring_mcp" coef="1"/>
    </fixed>
    <fixed name="couple_ring_little" class="coupling" stiffness="0.25" damping="0.015">
      <joint joint="ring_mcp" coef="-1"/>
      <joint joint="little_mcp" coef="1"/>
    </fixed>
  </tendon>
  <equality>
    <joint name="index_dip_pip" joint1="index_dip" joint2="index_pip" polycoef="0 0.7 0 0 0"/>
    <joint name="middle_dip_pip" joint1="middle_dip" joint2="middle_pip" polycoef="0 0.7 0 0 0"/>
    <joint name="ring_dip_pip" joint1="ring_dip" joint2="ring_pip" polycoef="0 0.7 0 0 0"/>
    <joint name="little_dip_pip" joint1="little_dip" joint2="little_pip" polycoef="0 0.7 0 0 0"/>
  </equality>
  <actuator>
    <motor name="thumb_flexor" tendon="thumb_flexor" ctrlrange="0 90"/>
    <motor name="thumb_extensor" tendon="thumb_extensor" ctrlrange="0 50"/>
    <motor name="thumb_abductor" tendon="thumb_abductor" ctrlrange="0 28"/>
    <motor name="thumb_adductor" tendon="thumb_adductor" ctrlrange="0 28"/>
    <motor name="index_flexor" tendon="index_flexor" ctrlrange="0 160"/>
    <motor name="index_extensor" tendon="index_extensor" ctrlrange="0 50"/>
    <motor name="index_abductor" tendon="index_abductor" ctrlrange="0 28"/>
    <motor name="index_adductor" tendon="index_adductor" ctrlrange="0 28"/>
    <motor name="middle_flexor" tendon="middle_flexor" ctrlrange="0 160"/>
    <motor name="middle_extensor" tendon="middle_extensor" ctrlrange="0 50"/>
    <motor name="middle_abductor" tendon="middle_abductor" ctrlrange="0 28"/>
    <motor name="middle_adductor" tendon="middle_adductor" ctrlrange="0 28"/>
    <motor name="ring_flexor" tendon="ring_flexor" ctrlrange="0 160"/>
    <motor name="ring_extensor" tendon="ring_extensor" ctrlrange="0 50"/>
    <motor name="ring_abductor" tendon="ring_abductor" ctrlrange="0 28"/>
    <motor name="ring_adductor" tendon="ring_adductor" ctrlrange="0 28"/>
    <motor name="little_flexor" tendon="little_flexor" ctrlrange="0 160"/>
    <motor name="little_extensor" tendon="little_extensor" ctrlrange="0 50"/>
    <motor name="little_abductor" tendon="little_abductor" ctrlrange="0 28"/>
    <motor name="little_adductor" tendon="little_adductor" ctrlrange="0 28"/>
  </actuator>
</mujoco>
