<mujoco model="gripper">
  <!-- The project's parallel-jaw gripper, mounted on the iiwa flange (see README.md). Frame: z = approach
       (out of the flange), y = finger travel, x = across the jaws. ctrl 0 = open, 1 = closed. -->
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="gripper">
      <joint type="slide" damping="5" armature="0.01" range="0 0.06"/>
      <default class="visual">
        <geom type="box" contype="0" conaffinity="0" group="2" material="gripper_metal"/>
      </default>
      <default class="collision">
        <!-- contype 2 = robot; conaffinity 1|4|8 = static world, human, cup -->
        <geom type="box" contype="2" conaffinity="13" group="3" condim="3" friction="0.6 0.005 0.0001"/>
        <default class="pad">
          <!-- rubber pads: high sliding friction and torsional friction (condim 4) so a two-point
               grasp cannot pivot about the jaw axis -->
          <geom condim="4" friction="1.2 0.02 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001" priority="1"/>
        </default>
      </default>
    </default>
  </default>

  <asset>
    <material name="gripper_metal" rgba="0.3 0.3 0.32 1" specular="0.6" shininess="0.4"/>
    <material name="gripper_pad" rgba="0.08 0.08 0.08 1" specular="0.1" shininess="0.1"/>
  </asset>

  <worldbody>
    <body name="hand" childclass="gripper" gravcomp="1">
      <inertial pos="0 0 0.02" mass="0.6" diaginertia="0.0015 0.0004 0.0015"/>
      <geom name="palm_visual" class="visual" size="0.03 0.09 0.02" pos="0 0 0.02"/>
      <geom name="palm_collision" class="collision" size="0.03 0.09 0.02" pos="0 0 0.02"/>
      <site name="grasp" pos="0 0 0.09" size="0.008" rgba="0 1 0 1" group="4"/>
      <body name="left_finger" pos="0 0 0.04" gravcomp="1">
        <inertial pos="0 0.073 0.04" mass="0.1" diaginertia="0.00007 0.00007 0.00001"/>
        <joint name="left_finger_joint" axis="0 -1 0"/>
        <geom name="left_finger_visual" class="visual" size="0.014 0.008 0.04" pos="0 0.073 0.04"/>
        <geom name="left_pad_visual" class="visual" size="0.012 0.002 0.03" pos="0 0.063 0.05" material="gripper_pad"/>
        <geom name="left_finger_collision" class="collision" size="0.014 0.008 0.04" pos="0 0.073 0.04"/>
        <geom name="left_pad_collision" class="pad" size="0.012 0.002 0.03" pos="0 0.063 0.05"/>
      </body>
      <body name="right_finger" pos="0 0 0.04" gravcomp="1">
        <inertial pos="0 -0.073 0.04" mass="0.1" diaginertia="0.00007 0.00007 0.00001"/>
        <joint name="right_finger_joint" axis="0 1 0"/>
        <geom name="right_finger_visual" class="visual" size="0.014 0.008 0.04" pos="0 -0.073 0.04"/>
        <geom name="right_pad_visual" class="visual" size="0.012 0.002 0.03" pos="0 -0.063 0.05" material="gripper_pad"/>
        <geom name="right_finger_collision" class="collision" size="0.014 0.008 0.04" pos="0 -0.073 0.04"/>
        <geom name="right_pad_collision" class="pad" size="0.012 0.002 0.03" pos="0 -0.063 0.05"/>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- mean finger closing travel (m): 0 open .. 0.06 closed -->
    <fixed name="split">
      <joint joint="left_finger_joint" coef="0.5"/>
      <joint joint="right_finger_joint" coef="0.5"/>
    </fixed>
  </tendon>

  <equality>
    <joint name="finger_coupling" joint1="left_finger_joint" joint2="right_finger_joint" polycoef="0 1 0 0 0"
           solref="0.005 1" solimp="0.95 0.99 0.001"/>
  </equality>

  <actuator>
    <!-- position servo on the tendon, ctrl in [0, 1] maps to a target travel of ctrl * 0.06 m
         (gain = kp * 0.06, kp = 2000 N/m, kv = 40 N s/m); the force limit of 40 N on the tendon
         squeezes each finger with 20 N when it is blocked by the cup -->
    <general name="fingers" tendon="split" ctrlrange="0 1" forcerange="-40 40" gainprm="120" biastype="affine"
             biasprm="0 -2000 -40"/>
  </actuator>
</mujoco>
