<?xml version="1.0"?>
<!--
  KUKA KR 6 R900 sixx (Agilus), written for ttdrake from the public joint table in
  shared/design/FACTS.md (ROS-Industrial description): joint origins (m), axes, position limits
  (rad) and speed limits (rad/s). No meshes: collision and visual geometry are simple primitives
  sized from the public data sheet. Inertias are of the right order (total arm about 52 kg), not
  identified values.

  Frames: base_link K (the base) at the foot of the robot (A1 axis, floor plate); link_i at
  joint A_i's origin; at q = 0 the arm points along +x_K, every joint frame parallel to K. link_6 is the A6
  flange: x_6 is the flange normal, the flange face 0.080 m beyond the wrist centre (the A5 axis).
  The racket (models/racket.sdf) is welded to link_6 by ttdrake.kinematics.robot.

  Joint angle in the model = controller axis angle in radians, no offsets (FACTS.md).
-->
<robot name="kr6r900sixx" xmlns:drake="http://drake.mit.edu">
  <material name="kuka_orange"><color rgba="0.96 0.47 0.0 1.0"/></material>
  <material name="kuka_black"><color rgba="0.1 0.1 0.1 1.0"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="-0.02 0 0.08"/>
      <mass value="15.0"/>
      <inertia ixx="0.12" ixy="0" ixz="0" iyy="0.12" iyz="0" izz="0.15"/>
    </inertial>
    <visual>
      <origin xyz="-0.02 0 0.1"/>
      <geometry><box size="0.26 0.24 0.2"/></geometry>
      <material name="kuka_black"/>
    </visual>
    <collision>
      <origin xyz="-0.02 0 0.1"/>
      <geometry><box size="0.26 0.24 0.2"/></geometry>
    </collision>
  </link>

  <!-- A1 housing (turret): from the base plate top up to the A2 axis. -->
  <link name="link_1">
    <inertial>
      <origin xyz="0.0 0 -0.09"/>
      <mass value="12.0"/>
      <inertia ixx="0.09" ixy="0" ixz="0" iyy="0.09" iyz="0" izz="0.06"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.09"/>
      <geometry><cylinder radius="0.1" length="0.18"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.09"/>
      <geometry><cylinder radius="0.1" length="0.18"/></geometry>
    </collision>
  </link>

  <!-- Upper arm: A2 axis to the elbow (A3 axis), 0.455 m along x_2. -->
  <link name="link_2">
    <inertial>
      <origin xyz="0.2 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.19" iyz="0" izz="0.19"/>
    </inertial>
    <visual>
      <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.06" length="0.4"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.06" length="0.4"/></geometry>
    </collision>
  </link>

  <!-- Elbow housing around the A3 axis. -->
  <link name="link_3">
    <inertial>
      <origin xyz="0.02 0 0.02"/>
      <mass value="5.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.07" length="0.14"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.07" length="0.14"/></geometry>
    </collision>
  </link>

  <!-- Forearm: rolls about A4 (-x_4), 0.420 m from the A4 origin to the wrist centre. The capsule
       starts 0.135 m beyond the elbow (the real forearm is slim there), so the elbow can fold to
       about 140 deg as the real one does without the primitives overlapping. -->
  <link name="link_4">
    <inertial>
      <origin xyz="0.2 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.05"/>
    </inertial>
    <visual>
      <origin xyz="0.26 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.045" length="0.16"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0.26 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><capsule radius="0.045" length="0.16"/></geometry>
    </collision>
  </link>

  <!-- Wrist housing around the wrist centre (A5 axis). -->
  <link name="link_5">
    <inertial>
      <origin xyz="0.0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.1"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.1"/></geometry>
    </collision>
  </link>

  <!-- A6 flange: frame on the flange face, x_6 the flange normal. -->
  <link name="link_6">
    <inertial>
      <origin xyz="-0.01 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0002"/>
    </inertial>
    <visual>
      <origin xyz="-0.015 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.032" length="0.03"/></geometry>
      <material name="kuka_black"/>
    </visual>
    <collision>
      <origin xyz="-0.015 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.032" length="0.03"/></geometry>
    </collision>
  </link>

  <!-- Joints: origins, axes and limits from FACTS.md (degrees converted to rad). -->
  <joint name="joint_a1" type="revolute">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0.400" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" velocity="6.283185307179586" effort="1000"/>
  </joint>
  <joint name="joint_a2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0.025 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.3161255787892263" upper="0.7853981633974483" velocity="5.235987755982989" effort="1000"/>
  </joint>
  <joint name="joint_a3" type="revolute">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0.455 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.722713633111154" velocity="6.283185307179586" effort="1000"/>
  </joint>
  <joint name="joint_a4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0 0 0.035" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-3.2288591161895095" upper="3.2288591161895095" velocity="6.649704450098396" effort="1000"/>
  </joint>
  <joint name="joint_a5" type="revolute">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0.420 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" velocity="6.771877497737998" effort="1000"/>
  </joint>
  <joint name="joint_a6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0.080 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-6.1086523819801535" upper="6.1086523819801535" velocity="10.733774899765127" effort="1000"/>
  </joint>

  <!-- The wrist's housings overlap by design at large A5 bends (the real wrist is built for
       +-120 deg): links 4, 5 and 6 do not collide with each other. -->
  <drake:collision_filter_group name="wrist">
    <drake:member link="link_4"/>
    <drake:member link="link_5"/>
    <drake:member link="link_6"/>
    <drake:ignored_collision_filter_group name="wrist"/>
  </drake:collision_filter_group>
</robot>
