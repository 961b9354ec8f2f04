<mujoco model="iiwa14">
  <!-- KUKA LBR iiwa 14 R820 with primitive geoms; numbers from ../shared/specs/arm.md (see README.md). -->
  <compiler angle="radian" autolimits="true"/>

  <option integrator="implicitfast" timestep="0.002"/>

  <custom>
    <!-- joint velocity limits (rad/s), joint1..joint7; read by the controller -->
    <numeric name="velocity_limits" data="1.4835 1.4835 1.7453 1.3090 2.2689 2.3562 2.3562"/>
  </custom>

  <default>
    <default class="iiwa">
      <joint axis="0 0 1" damping="0.5" armature="0.1"/>
      <general gaintype="fixed" biastype="affine" gainprm="2000" biasprm="0 -2000 -200"/>
      <default class="visual">
        <geom type="capsule" contype="0" conaffinity="0" group="2" material="orange"/>
      </default>
      <default class="collision">
        <!-- contype 2 = robot; conaffinity 1|4|8 = static world, human, cup (no self-collision) -->
        <geom type="capsule" contype="2" conaffinity="13" group="3" condim="3" friction="0.6 0.005 0.0001"/>
      </default>
      <default class="joint1">
        <joint range="-2.96706 2.96706"/>
        <general ctrlrange="-2.96706 2.96706" forcerange="-320 320"/>
      </default>
      <default class="joint2">
        <joint range="-2.0944 2.0944"/>
        <general ctrlrange="-2.0944 2.0944" forcerange="-320 320"/>
      </default>
      <default class="joint3">
        <joint range="-2.96706 2.96706"/>
        <general ctrlrange="-2.96706 2.96706" forcerange="-176 176"/>
      </default>
      <default class="joint4">
        <joint range="-2.0944 2.0944"/>
        <general ctrlrange="-2.0944 2.0944" forcerange="-176 176"/>
      </default>
      <default class="joint5">
        <joint range="-2.96706 2.96706"/>
        <general ctrlrange="-2.96706 2.96706" forcerange="-110 110"/>
      </default>
      <default class="joint6">
        <joint range="-2.0944 2.0944"/>
        <general ctrlrange="-2.0944 2.0944" forcerange="-40 40"/>
      </default>
      <default class="joint7">
        <joint range="-3.05433 3.05433"/>
        <general ctrlrange="-3.05433 3.05433" forcerange="-40 40"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="orange" rgba="0.95 0.45 0.1 1" specular="0.5" shininess="0.25"/>
    <material name="grey" rgba="0.35 0.35 0.38 1" specular="0.5" shininess="0.25"/>
    <material name="dark" rgba="0.1 0.1 0.1 1" specular="0.3" shininess="0.2"/>
  </asset>

  <worldbody>
    <body name="base" childclass="iiwa">
      <inertial pos="-0.1 0 0.07" mass="5" diaginertia="0.05 0.06 0.03"/>
      <geom name="base_visual" class="visual" type="cylinder" size="0.11 0.0775" pos="0 0 0.0775" material="grey"/>
      <geom name="base_collision" class="collision" type="cylinder" size="0.11 0.0775" pos="0 0 0.0775"/>
      <body name="link1" pos="0 0 0.1575" gravcomp="1">
        <inertial pos="0 -0.03 0.12" mass="5.76" diaginertia="0.0333 0.033 0.0123"/>
        <joint name="joint1" class="joint1"/>
        <geom name="link1_visual" class="visual" size="0.075" fromto="0 0 0.02 0 0 0.2025" material="grey"/>
        <geom name="link1_collision" class="collision" size="0.075" fromto="0 0 0.02 0 0 0.2025"/>
        <body name="link2" pos="0 0 0.2025" quat="0 0 1 1" gravcomp="1">
          <inertial pos="0.0003 0.059 0.042" quat="0 0 1 1" mass="6.35" diaginertia="0.0305 0.0304 0.011"/>
          <joint name="joint2" class="joint2"/>
          <geom name="link2_visual" class="visual" size="0.07" fromto="0 0 0 0 0.2045 0"/>
          <geom name="link2_collision" class="collision" size="0.07" fromto="0 0 0 0 0.2045 0"/>
          <body name="link3" pos="0 0.2045 0" quat="0 0 1 1" gravcomp="1">
            <inertial pos="0 0.03 0.13" mass="3.5" diaginertia="0.025 0.0238 0.0076"/>
            <joint name="joint3" class="joint3"/>
            <geom name="link3_visual" class="visual" size="0.065" fromto="0 0 0 0 0 0.2155" material="grey"/>
            <geom name="link3_collision" class="collision" size="0.065" fromto="0 0 0 0 0 0.2155"/>
            <body name="link4" pos="0 0 0.2155" quat="1 1 0 0" gravcomp="1">
              <inertial pos="0 0.067 0.034" quat="1 1 0 0" mass="3.5" diaginertia="0.017 0.0164 0.006"/>
              <joint name="joint4" class="joint4"/>
              <geom name="link4_visual" class="visual" size="0.065" fromto="0 0 0 0 0.1845 0"/>
              <geom name="link4_collision" class="collision" size="0.065" fromto="0 0 0 0 0.1845 0"/>
              <body name="link5" pos="0 0.1845 0" quat="0 0 1 1" gravcomp="1">
                <inertial pos="0.0001 0.021 0.076" mass="3.5" diaginertia="0.01 0.0087 0.00449"/>
                <joint name="joint5" class="joint5"/>
                <geom name="link5_visual" class="visual" size="0.06" fromto="0 0 0 0 0 0.2155" material="grey"/>
                <geom name="link5_collision" class="collision" size="0.06" fromto="0 0 0 0 0 0.2155"/>
                <body name="link6" pos="0 0 0.2155" quat="1 1 0 0" gravcomp="1">
                  <inertial pos="0 0.0006 0.0004" quat="1 1 0 0" mass="1.8" diaginertia="0.0049 0.0047 0.0036"/>
                  <joint name="joint6" class="joint6"/>
                  <geom name="link6_visual" class="visual" size="0.06" fromto="0 -0.02 0 0 0.04 0"/>
                  <geom name="link6_collision" class="collision" size="0.06" fromto="0 -0.02 0 0 0.04 0"/>
                  <body name="link7" pos="0 0.081 0" quat="0 0 1 1" gravcomp="1">
                    <inertial pos="0 0 0.02" mass="1.2" diaginertia="0.001 0.001 0.001"/>
                    <joint name="joint7" class="joint7"/>
                    <geom name="link7_visual" class="visual" type="cylinder" size="0.045 0.0225" pos="0 0 0.0225" material="dark"/>
                    <geom name="link7_collision" class="collision" type="cylinder" size="0.045 0.0225" pos="0 0 0.0225"/>
                    <site name="flange" pos="0 0 0.045" size="0.01" rgba="1 0 0 1" group="4"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="actuator1" class="joint1" joint="joint1"/>
    <general name="actuator2" class="joint2" joint="joint2"/>
    <general name="actuator3" class="joint3" joint="joint3"/>
    <general name="actuator4" class="joint4" joint="joint4"/>
    <general name="actuator5" class="joint5" joint="joint5"/>
    <general name="actuator6" class="joint6" joint="joint6"/>
    <general name="actuator7" class="joint7" joint="joint7"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0.785398 0 -1.5708 0 0 0" ctrl="0 0.785398 0 -1.5708 0 0 0"/>
  </keyframe>
</mujoco>
