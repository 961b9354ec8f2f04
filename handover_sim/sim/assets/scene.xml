<mujoco model="handover_scene">
  <!-- The handover world: floor, robot pedestal, lights, cameras. scene.py attaches iiwa14.xml (with
       gripper.xml on its flange), human.xml and cup.xml into this file with dm_control.mjcf. -->
  <compiler angle="radian" autolimits="true"/>

  <!-- 2 ms steps with the implicit-in-velocity integrator keep the stiff finger/cup contacts and the
       kv = 200 arm servos stable; elliptic friction cones with impratio 10 stop the held cup creeping. -->
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <statistic center="1.0 0 0.9" extent="2.2"/>

  <visual>
    <global offwidth="1280" offheight="720" azimuth="-60" elevation="-20"/>
    <headlight diffuse="0.5 0.5 0.5" ambient="0.25 0.25 0.25" specular="0 0 0"/>
    <!-- no multisampling: Mesa's software EGL renders 4x MSAA several times slower -->
    <quality shadowsize="2048" offsamples="0"/>
    <rgba haze="0.15 0.25 0.35 1"/>
  </visual>

  <default>
    <default class="scene">
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2"/>
      </default>
      <default class="collision">
        <!-- contype 1 = static world; conaffinity 2|8 = robot, cup -->
        <geom contype="1" conaffinity="10" group="3" condim="3" friction="0.8 0.005 0.0001"/>
      </default>
    </default>
  </default>

  <asset>
    <texture name="skybox" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.85" rgb2="0.1 0.15 0.2" width="512" height="3072"/>
    <texture name="floor_grid" type="2d" builtin="checker" mark="edge" rgb1="0.32 0.34 0.36" rgb2="0.26 0.28 0.3"
             markrgb="0.7 0.7 0.7" width="300" height="300"/>
    <material name="floor" texture="floor_grid" texuniform="true" texrepeat="4 4" reflectance="0.1"/>
    <material name="pedestal" rgba="0.55 0.55 0.58 1" specular="0.3" shininess="0.3"/>
  </asset>

  <worldbody>
    <light name="key_light" pos="0.5 -1.5 3.5" dir="0.1 0.4 -1" directional="true" castshadow="true" diffuse="0.6 0.6 0.6"/>
    <light name="fill_light" pos="2.5 1.5 3" dir="-0.5 -0.4 -1" directional="true" castshadow="false" diffuse="0.3 0.3 0.3"/>
    <geom name="floor" class="collision" type="plane" size="0 0 0.05" material="floor" group="2"/>
    <!-- the robot's base frame is at (0, 0, 0.75), on top of this pedestal -->
    <geom name="pedestal" class="collision" type="box" size="0.2 0.2 0.375" pos="-0.05 0 0.375" material="pedestal" group="2"/>
    <camera name="overview" pos="-0.9 -2.3 2.1" xyaxes="0.7710 -0.6369 0 0.2291 0.2773 0.9331" fovy="50"/>
    <camera name="side" pos="0.9 -2.9 1.15" xyaxes="1 0 0 0 0.0517 0.9987" fovy="55"/>
    <camera name="handover" pos="0.35 -1.0 1.45" xyaxes="0.9285 -0.3714 0 0.1293 0.3233 0.9374" fovy="50"/>
    <camera name="robot_view" pos="-1.0 0 1.6" xyaxes="0 -1 0 0.3011 0 0.9536" fovy="50"/>
  </worldbody>
</mujoco>
