<mujoco model="human">
  <!-- A simple person handing over a cup, facing -x, right arm (+y side) holding the cup.
       Every body is a mocap body: scene.py places the torso, upper arm and forearm by a 2-link arm
       solution each time the wrist is set. Geoms collide with the robot only (contype 4, conaffinity 2). -->
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="human">
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" material="skin"/>
      </default>
      <default class="collision">
        <geom contype="4" conaffinity="2" group="2" condim="1" material="shirt"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="skin" rgba="0.87 0.7 0.58 1" specular="0.2" shininess="0.2"/>
    <material name="shirt" rgba="0.25 0.55 0.35 1" specular="0.1" shininess="0.1"/>
    <material name="trousers" rgba="0.2 0.22 0.35 1" specular="0.1" shininess="0.1"/>
  </asset>

  <worldbody>
    <!-- torso frame: on the floor under the pelvis; the right shoulder is at (0, 0.2, 1.40) -->
    <body name="torso" mocap="true" pos="2.3 0.1 0">
      <geom name="left_leg" class="collision" type="capsule" size="0.07" fromto="0 -0.1 0.07 0 -0.1 0.9" material="trousers"/>
      <geom name="right_leg" class="collision" type="capsule" size="0.07" fromto="0 0.1 0.07 0 0.1 0.9" material="trousers"/>
      <geom name="chest" class="collision" type="capsule" size="0.14" fromto="0 0 0.98 0 0 1.3"/>
      <geom name="shoulders" class="collision" type="capsule" size="0.06" fromto="0 -0.2 1.38 0 0.2 1.38"/>
      <geom name="neck" class="visual" type="capsule" size="0.045" fromto="0 0 1.4 0 0 1.52"/>
      <geom name="head" class="collision" type="sphere" size="0.1" pos="0 0 1.62" material="skin"/>
      <geom name="left_upper_arm" class="collision" type="capsule" size="0.045" fromto="0 -0.22 1.38 0.02 -0.24 1.09"/>
      <geom name="left_forearm" class="collision" type="capsule" size="0.04" fromto="0.02 -0.24 1.09 -0.05 -0.25 0.83" material="skin"/>
    </body>
    <!-- upper arm (0.30 m) and forearm (0.27 m): capsules along the body z axis, centred -->
    <body name="upper_arm" mocap="true" pos="2.3 0.3 1.25">
      <geom name="right_upper_arm" class="collision" type="capsule" size="0.045" fromto="0 0 -0.15 0 0 0.15"/>
    </body>
    <body name="forearm" mocap="true" pos="2.15 0.3 0.95">
      <geom name="right_forearm" class="collision" type="capsule" size="0.04" fromto="0 0 -0.135 0 0 0.135" material="skin"/>
    </body>
    <!-- the wrist: the point the scripted human moves; the hand grips the cup on its far (+x) side -->
    <body name="wrist" mocap="true" pos="2.0 0.3 0.95">
      <site name="wrist" size="0.01" rgba="1 0 1 1" group="4"/>
      <geom name="wrist_joint" class="collision" type="sphere" size="0.035" material="skin"/>
      <geom name="palm" class="collision" type="box" size="0.015 0.04 0.045" pos="-0.035 0 0" material="skin"/>
    </body>
  </worldbody>
</mujoco>
