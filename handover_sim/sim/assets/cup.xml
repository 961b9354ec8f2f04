<mujoco model="cup">
  <!-- A 0.3 kg cup: cylinder of radius 0.035 m and height 0.10 m (a mug). Frame at its centre, z up.
       The site cup_grasp is the pose the gripper's grasp site must reach. Free joint added by scene.py. -->
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="cup">
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" material="cup_ceramic"/>
      </default>
      <default class="collision">
        <!-- contype 8 = cup; conaffinity 1|2 = static world, robot (the human's hand does not collide) -->
        <geom contype="8" conaffinity="3" group="3" condim="4" friction="1.0 0.02 0.0001"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="cup_ceramic" rgba="0.15 0.45 0.85 1" specular="0.6" shininess="0.6"/>
    <material name="cup_coffee" rgba="0.25 0.13 0.05 1" specular="0.2" shininess="0.2"/>
  </asset>

  <worldbody>
    <body name="cup" childclass="cup">
      <inertial pos="0 0 -0.01" mass="0.3" diaginertia="0.00035 0.00035 0.0002"/>
      <geom name="cup_visual" class="visual" type="cylinder" size="0.035 0.05"/>
      <geom name="coffee_visual" class="visual" type="cylinder" size="0.03 0.001" pos="0 0 0.05" material="cup_coffee"/>
      <geom name="cup_collision" class="collision" type="cylinder" size="0.035 0.05"/>
      <site name="cup" size="0.008" rgba="0 0 1 1" group="4"/>
      <site name="cup_grasp" xyaxes="0 0 -1 0 1 0" size="0.008" rgba="1 1 0 1" group="4"/>
    </body>
  </worldbody>
</mujoco>
