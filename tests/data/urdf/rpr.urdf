<?xml version="1.0"?>
<!-- A small test arm written for jaxforce's tests (revolute, prismatic, revolute): joint axes off
     the frame axes, origins with rpy, a fixed link with mass between moving joints, an inertial
     with its own rpy, a massless link and a side link hanging off the chain. Public domain. -->
<robot name="rpr">
  <link name="base"/>
  <link name="l1">
    <inertial>
      <origin xyz="0.02 0.01 0.12" rpy="0.1 -0.2 0.3"/>
      <mass value="2.0"/>
      <inertia ixx="0.02" ixy="0.001" ixz="-0.002" iyy="0.03" iyz="0.0015" izz="0.015"/>
    </inertial>
  </link>
  <link name="l1_plate">
    <inertial>
      <origin xyz="0.0 0.05 0.0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.0015"/>
    </inertial>
  </link>
  <link name="l2">
    <inertial>
      <origin xyz="0.0 0.0 -0.1" rpy="0.4 0.0 -0.5"/>
      <mass value="1.2"/>
      <inertia ixx="0.012" ixy="0.0005" ixz="0.0" iyy="0.010" iyz="-0.001" izz="0.004"/>
    </inertial>
  </link>
  <link name="l2_spacer"/>
  <link name="l3">
    <inertial>
      <origin xyz="0.05 -0.02 0.03" rpy="0 0.3 0"/>
      <mass value="0.7"/>
      <inertia ixx="0.003" ixy="0.0" ixz="0.0004" iyy="0.004" iyz="0.0" izz="0.002"/>
    </inertial>
  </link>
  <link name="sensor">
    <inertial>
      <origin xyz="0 0 0.01"/>
      <mass value="0.1"/>
      <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/>
    </inertial>
  </link>
  <link name="tip"/>
  <joint name="j1" type="revolute">
    <parent link="base"/>
    <child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0.2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="50" velocity="2"/>
    <dynamics damping="0.5" friction="0.2"/>
  </joint>
  <joint name="plate" type="fixed">
    <parent link="l1"/>
    <child link="l1_plate"/>
    <origin xyz="0.1 0 0.2" rpy="0.3 0 0"/>
  </joint>
  <joint name="j2" type="prismatic">
    <parent link="l1_plate"/>
    <child link="l2"/>
    <origin xyz="0.05 0.0 0.05" rpy="-0.4 0.6 0.1"/>
    <axis xyz="0.6 0 0.8"/>
    <limit lower="-0.1" upper="0.3" effort="200" velocity="0.5"/>
  </joint>
  <joint name="spacer" type="fixed">
    <parent link="l2"/>
    <child link="l2_spacer"/>
    <origin xyz="0 0.03 -0.2"/>
  </joint>
  <joint name="side" type="fixed">
    <parent link="l2"/>
    <child link="sensor"/>
    <origin xyz="0.02 0.02 0" rpy="0 1.0 0"/>
  </joint>
  <joint name="j3" type="continuous">
    <parent link="l2_spacer"/>
    <child link="l3"/>
    <origin xyz="0 0 0" rpy="1.2 0 0"/>
    <axis xyz="0 -1 0"/>
  </joint>
  <joint name="tool" type="fixed">
    <parent link="l3"/>
    <child link="tip"/>
    <origin xyz="0.1 0 0.05" rpy="0 0 0.5"/>
  </joint>
</robot>
