<!--
  Repositioning world: a fixed-torso dual-arm humanoid beside a height-adjustable bed
  with a supine, knees-bent mannequin on it.

  Frames: world z up. The robot stands on the bed's near side (y < 0) facing +y, so its
  left is -x. The bed's near long edge is the line y = 0; the bed spans x in [-1.025, 1.025]
  and y in [0, 0.95]. The mannequin lies along x with its head toward -x (the robot's left).

  Collision classes (contype / conaffinity bits): 1 = bed and rail, 2 = mannequin,
  4 = robot. Robot-robot and mannequin-mannequin pairs never collide, which keeps the
  contact count (and the step time) low.

  The bed height is a run-time setting: World moves the "bed" body (mattress top = its
  origin) and re-places the mannequin, nothing here is regenerated.
-->
<mujoco model="repositioning">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="5"/>

  <visual>
    <global offwidth="64" offheight="64"/>
    <quality shadowsize="0" offsamples="0" numslices="8" numstacks="4" numquads="1"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.55 0.55 0.55" specular="0 0 0"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0" condim="3" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <default class="robot_link">
      <geom type="capsule" rgba="0.82 0.84 0.88 1" contype="4" conaffinity="3"/>
    </default>
    <default class="rubber">
      <!-- rubber-covered palm and fingertips: high friction -->
      <geom type="box" rgba="0.18 0.18 0.2 1" contype="4" conaffinity="3" condim="4"
            friction="1.4 0.02 0.002"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <default class="mannequin">
      <geom rgba="0.93 0.82 0.72 1" contype="2" conaffinity="5" friction="0.8 0.02 0.001" condim="3"/>
    </default>
    <default class="arm_joint">
      <joint type="hinge" armature="0.05" damping="0.5" actuatorgravcomp="true"/>
    </default>
  </default>

  <asset>
    <texture name="floor_tex" type="2d" builtin="checker" rgb1="0.42 0.44 0.46" rgb2="0.36 0.38 0.4" width="64" height="64"/>
    <material name="floor_mat" texture="floor_tex" texrepeat="8 8"/>
    <material name="mattress" rgba="0.55 0.72 0.86 1"/>
    <material name="bedframe" rgba="0.35 0.33 0.32 1"/>
    <material name="rail" rgba="0.85 0.65 0.15 1"/>
  </asset>

  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1" material="floor_mat" class="visual"/>

    <!-- Bed: origin = mattress top, centred on the bed; z set at run time (0.54-0.73 m). -->
    <body name="bed" pos="0 0.475 0.65">
      <geom name="mattress" type="box" size="1.025 0.475 0.075" pos="0 0 -0.075" material="mattress"
            contype="1" conaffinity="6" priority="1" friction="0.35 0.01 0.001" condim="3"/>
      <geom name="bed_base" type="box" size="1.0 0.45 0.4" pos="0 0 -0.55" material="bedframe" class="visual"/>
      <!-- handrail on the robot's left (head end, near edge) -->
      <geom name="rail_post_a" type="capsule" fromto="-0.98 -0.44 -0.05 -0.98 -0.44 0.32" size="0.015"
            material="rail" contype="1" conaffinity="4"/>
      <geom name="rail_post_b" type="capsule" fromto="-0.76 -0.44 -0.05 -0.76 -0.44 0.32" size="0.015"
            material="rail" contype="1" conaffinity="4"/>
      <geom name="rail_bar" type="capsule" fromto="-0.98 -0.44 0.32 -0.76 -0.44 0.32" size="0.018"
            material="rail" contype="1" conaffinity="4"/>
    </body>

    <!-- Robot: fixed torso and head (as in the paper, head and torso joints are locked). -->
    <body name="robot_torso" pos="-0.2 -0.09 0">
      <geom name="robot_column" type="cylinder" fromto="0 -0.08 0 0 -0.08 0.92" size="0.09" rgba="0.3 0.32 0.36 1" class="visual"/>
      <geom name="robot_chest" type="box" pos="0 -0.05 1.06" size="0.17 0.1 0.16" rgba="0.9 0.9 0.92 1" class="visual"/>
      <geom name="robot_neck" type="cylinder" fromto="0 -0.05 1.22 0 -0.05 1.32" size="0.04" rgba="0.3 0.32 0.36 1" class="visual"/>
      <body name="robot_head" pos="0 -0.04 1.41">
        <geom name="robot_head_shell" type="box" size="0.09 0.09 0.085" rgba="0.92 0.92 0.94 1" class="visual"/>
        <geom name="eye_l_ring" type="cylinder" pos="-0.035 0.09 0.0" euler="1.5708 0 0" size="0.018 0.004" rgba="0.1 0.1 0.12 1" class="visual"/>
        <geom name="eye_r_ring" type="cylinder" pos="0.035 0.09 0.0" euler="1.5708 0 0" size="0.018 0.004" rgba="0.1 0.1 0.12 1" class="visual"/>
        <!-- cameras look along -z; image right = world +x, image up tilted forward/up -->
        <camera name="left_eye" pos="-0.035 0.095 0" xyaxes="0.992 0.124 -0.000 -0.107 0.860 0.499" fovy="85"/>
        <camera name="right_eye" pos="0.035 0.095 0" xyaxes="0.992 0.124 -0.000 -0.107 0.860 0.499" fovy="85"/>
      </body>

      <!-- LEFT ARM (robot's left = -x). Zero pose: arm hanging down, palm facing forward (+y). -->
      <body name="left_upper_arm" gravcomp="1" pos="-0.2 0 1.20">
        <joint name="left_j1" class="arm_joint" axis="1 0 0" range="-1.2 3.0"/>
        <joint name="left_j2" class="arm_joint" axis="0 1 0" range="-0.6 1.8"/>
        <joint name="left_j3" class="arm_joint" axis="0 0 1" range="-1.8 1.8"/>
        <inertial pos="0 0 -0.18" mass="2.0" diaginertia="0.025 0.025 0.003"/>
        <geom name="left_upper_arm_geom" class="robot_link" fromto="0 0 -0.03 0 0 -0.35" size="0.045"/>
        <body name="left_forearm" gravcomp="1" pos="0 0 -0.38">
          <joint name="left_j4" class="arm_joint" axis="1 0 0" range="0 2.5"/>
          <joint name="left_j5" class="arm_joint" axis="0 0 1" range="-2.0 2.0"/>
          <inertial pos="0 0 -0.17" mass="1.2" diaginertia="0.013 0.013 0.0015"/>
          <geom name="left_forearm_geom" class="robot_link" fromto="0 0 -0.03 0 0 -0.31" size="0.035"/>
          <body name="left_hand" gravcomp="1" pos="0 0 -0.38">
            <joint name="left_j6" class="arm_joint" axis="1 0 0" range="-1.3 1.3"/>
            <joint name="left_j7" class="arm_joint" axis="0 1 0" range="-1.0 1.0"/>
            <inertial pos="0 0 -0.09" mass="0.45" diaginertia="0.0015 0.0012 0.0005"/>
            <geom name="left_palm" class="rubber" pos="0 0 -0.065" size="0.042 0.011 0.055"/>
            <geom name="left_fingers" class="rubber" pos="0 0 -0.155" size="0.038 0.009 0.035"/>
            <site name="left_palm_site" pos="0 0.011 -0.09" size="0.01" rgba="1 0.2 0.2 1" group="4"/>
          </body>
        </body>
      </body>

      <!-- RIGHT ARM (mirror: j2 axis flipped so + is abduction for both arms) -->
      <body name="right_upper_arm" gravcomp="1" pos="0.2 0 1.20">
        <joint name="right_j1" class="arm_joint" axis="1 0 0" range="-1.2 3.0"/>
        <joint name="right_j2" class="arm_joint" axis="0 -1 0" range="-0.6 1.8"/>
        <joint name="right_j3" class="arm_joint" axis="0 0 -1" range="-1.8 1.8"/>
        <inertial pos="0 0 -0.18" mass="2.0" diaginertia="0.025 0.025 0.003"/>
        <geom name="right_upper_arm_geom" class="robot_link" fromto="0 0 -0.03 0 0 -0.35" size="0.045"/>
        <body name="right_forearm" gravcomp="1" pos="0 0 -0.38">
          <joint name="right_j4" class="arm_joint" axis="1 0 0" range="0 2.5"/>
          <joint name="right_j5" class="arm_joint" axis="0 0 -1" range="-2.0 2.0"/>
          <inertial pos="0 0 -0.17" mass="1.2" diaginertia="0.013 0.013 0.0015"/>
          <geom name="right_forearm_geom" class="robot_link" fromto="0 0 -0.03 0 0 -0.31" size="0.035"/>
          <body name="right_hand" gravcomp="1" pos="0 0 -0.38">
            <joint name="right_j6" class="arm_joint" axis="1 0 0" range="-1.3 1.3"/>
            <joint name="right_j7" class="arm_joint" axis="0 -1 0" range="-1.0 1.0"/>
            <inertial pos="0 0 -0.09" mass="0.45" diaginertia="0.0015 0.0012 0.0005"/>
            <geom name="right_palm" class="rubber" pos="0 0 -0.065" size="0.042 0.011 0.055"/>
            <geom name="right_fingers" class="rubber" pos="0 0 -0.155" size="0.038 0.009 0.035"/>
            <site name="right_palm_site" pos="0 0.011 -0.09" size="0.01" rgba="0.2 0.2 1 1" group="4"/>
          </body>
        </body>
      </body>
    </body>

    <!--
      Mannequin (1.8 m, 8 kg): pelvis carries the free joint, so nothing welds it to the bed.
      Hip hinge (axis +y, + = sitting up) has a frictionloss that sets the ~72 N needed under
      the upper back; the head sphere beside a thinner neck leaves a gap above the mattress
      for a flat hand.
    -->
    <body name="mannequin_pelvis" pos="0.05 0.24 0.75">
      <freejoint name="mannequin_root"/>
      <geom name="pelvis" class="mannequin" type="box" size="0.1 0.17 0.09" mass="2.0"/>
      <body name="mannequin_torso" pos="-0.08 0 0">
        <joint name="mannequin_hip" type="hinge" axis="0 1 0" range="-0.15 1.6" frictionloss="14" solreffriction="0.004 1" solimpfriction="0.99 0.999 0.001"
               stiffness="4" damping="4" armature="0.02"/>
        <geom name="torso" class="mannequin" type="box" pos="-0.25 0 0" size="0.25 0.2 0.095" mass="2.6"/>
        <geom name="left_arm" class="mannequin" type="capsule" fromto="-0.44 0.215 0.0 -0.16 0.215 0.0" size="0.04" mass="0.2"/>
        <geom name="left_lower_arm" class="mannequin" type="capsule" fromto="-0.16 0.215 0.02 -0.02 0.02 0.12" size="0.035" mass="0.15"/>
        <geom name="right_arm" class="mannequin" type="capsule" fromto="-0.44 -0.215 0.0 -0.16 -0.215 0.0" size="0.04" mass="0.2"/>
        <geom name="right_lower_arm" class="mannequin" type="capsule" fromto="-0.16 -0.215 0.02 -0.04 -0.02 0.135" size="0.035" mass="0.15"/>
        <body name="mannequin_neck" pos="-0.5 0 0">
          <joint name="mannequin_neck_joint" type="hinge" axis="0 1 0" range="-0.6 0.6" stiffness="6" damping="0.6"/>
          <!-- the head turns sideways easily and slides on the sheet: ~1 N at the head visibly moves it -->
          <joint name="mannequin_neck_yaw" type="hinge" axis="0 0 1" range="-0.7 0.7" stiffness="1.0" damping="0.2"/>
          <geom name="neck" class="mannequin" type="capsule" fromto="0 0 0 -0.15 0 0" size="0.042" mass="0.15"/>
          <body name="mannequin_head" pos="-0.24 0 0.005">
            <geom name="head" class="mannequin" type="sphere" size="0.095" mass="0.75" priority="2" friction="0.08 0.005 0.0005"/>
          </body>
        </body>
      </body>
      <!-- bent legs: thighs rise ~40 deg, shins come back down to the feet -->
      <body name="mannequin_thigh_l" pos="0.07 0.1 0" euler="0 -0.7 0">
        <joint name="mannequin_hip_l" type="hinge" axis="0 1 0" range="-0.6 0.6" stiffness="40" damping="2"/>
        <geom name="thigh_l" class="mannequin" type="capsule" fromto="0 0 0 0.43 0 0" size="0.065" mass="0.55"/>
        <body name="mannequin_shin_l" pos="0.43 0 0" euler="0 1.55 0">
          <joint name="mannequin_knee_l" type="hinge" axis="0 1 0" range="-0.6 0.6" stiffness="40" damping="2"/>
          <geom name="shin_l" class="mannequin" type="capsule" fromto="0 0 0 0.42 0 0" size="0.05" mass="0.3"/>
          <geom name="foot_l" class="mannequin" type="sphere" pos="0.43 0 0" size="0.05" mass="0.05"/>
        </body>
      </body>
      <body name="mannequin_thigh_r" pos="0.07 -0.1 0" euler="0 -0.7 0">
        <joint name="mannequin_hip_r" type="hinge" axis="0 1 0" range="-0.6 0.6" stiffness="40" damping="2"/>
        <geom name="thigh_r" class="mannequin" type="capsule" fromto="0 0 0 0.43 0 0" size="0.065" mass="0.55"/>
        <body name="mannequin_shin_r" pos="0.43 0 0" euler="0 1.55 0">
          <joint name="mannequin_knee_r" type="hinge" axis="0 1 0" range="-0.6 0.6" stiffness="40" damping="2"/>
          <geom name="shin_r" class="mannequin" type="capsule" fromto="0 0 0 0.42 0 0" size="0.05" mass="0.3"/>
          <geom name="foot_r" class="mannequin" type="sphere" pos="0.43 0 0" size="0.05" mass="0.05"/>
        </body>
      </body>
    </body>
  </worldbody>

  <!--
    Torque motors; the impedance law (K, D, gravity compensation) is set by studio.control
    through the actuators' gain/bias parameters, so the physics loop runs entirely in C.
  -->
  <actuator>
    <general name="left_j1"  joint="left_j1"  forcerange="-80 80"/>
    <general name="left_j2"  joint="left_j2"  forcerange="-80 80"/>
    <general name="left_j3"  joint="left_j3"  forcerange="-40 40"/>
    <general name="left_j4"  joint="left_j4"  forcerange="-50 50"/>
    <general name="left_j5"  joint="left_j5"  forcerange="-15 15"/>
    <general name="left_j6"  joint="left_j6"  forcerange="-15 15"/>
    <general name="left_j7"  joint="left_j7"  forcerange="-15 15"/>
    <general name="right_j1" joint="right_j1" forcerange="-80 80"/>
    <general name="right_j2" joint="right_j2" forcerange="-80 80"/>
    <general name="right_j3" joint="right_j3" forcerange="-40 40"/>
    <general name="right_j4" joint="right_j4" forcerange="-50 50"/>
    <general name="right_j5" joint="right_j5" forcerange="-15 15"/>
    <general name="right_j6" joint="right_j6" forcerange="-15 15"/>
    <general name="right_j7" joint="right_j7" forcerange="-15 15"/>
  </actuator>
</mujoco>
