<?xml version="1.0"?>
<!-- Unimation Puma 560, written from the standard DH table of Corke's mdl_puma560
     (P. Corke, B. Armstrong-Helouvry, "A search for consensus among model parameters
     reported for the PUMA 560 robot", ICRA 1994):
       a     = [0, 0.4318, 0.0203, 0, 0, 0]            m
       d     = [0, 0, 0.15005, 0.4318, 0, 0]           m
       alpha = [pi/2, 0, -pi/2, pi/2, -pi/2, 0]        rad, all joint offsets 0
       qlim  = [-160 160; -45 225; -225 45; -110 170; -100 100; -266 266] deg
     One DH link A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i) is joint_i (about z) followed by
     the fixed origin of joint_{i+1}: xyz="a_i 0 d_i" rpy="alpha_i 0 0". puma_link_0 is DH
     frame 0 (the shoulder: joint 1 and 2 axes meet there, d1 = 0); puma_flange is DH frame 6
     (the wrist centre, since d6 = 0). The pedestal, puma_base_link to puma_link_0, is
     0.672 m high: a free choice (the DH table starts at the shoulder), so that the robot base
     frame sits on the floor/table. Masses are Corke's link masses (link 1: nominal);
     inertias and velocity limits are nominal (not used by kinematics). -->
<robot name="puma560">
  <link name="puma_base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.336" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.672"/></geometry>
    </visual>
  </link>
  <joint name="puma_pedestal" type="fixed">
    <parent link="puma_base_link"/>
    <child link="puma_link_0"/>
    <origin xyz="0 0 0.672" rpy="0 0 0"/>
  </joint>
  <link name="puma_link_0">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <joint name="puma_joint_1" type="revolute">
    <parent link="puma_link_0"/>
    <child link="puma_link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.792526803190927" upper="2.792526803190927" effort="100" velocity="2.0"/>
  </joint>
  <link name="puma_link_1">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/>
    </inertial>
  </link>
  <joint name="puma_joint_2" type="revolute">
    <parent link="puma_link_1"/>
    <child link="puma_link_2"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.7853981633974483" upper="3.9269908169872414" effort="100" velocity="2.0"/>
  </joint>
  <link name="puma_link_2">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="17.4"/>
      <inertia ixx="0.174" ixy="0" ixz="0" iyy="0.174" iyz="0" izz="0.174"/>
    </inertial>
  </link>
  <joint name="puma_joint_3" type="revolute">
    <parent link="puma_link_2"/>
    <child link="puma_link_3"/>
    <origin xyz="0.4318 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.9269908169872414" upper="0.7853981633974483" effort="100" velocity="2.0"/>
  </joint>
  <link name="puma_link_3">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="4.8"/>
      <inertia ixx="0.048" ixy="0" ixz="0" iyy="0.048" iyz="0" izz="0.048"/>
    </inertial>
  </link>
  <joint name="puma_joint_4" type="revolute">
    <parent link="puma_link_3"/>
    <child link="puma_link_4"/>
    <origin xyz="0.0203 0 0.15005" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.9198621771937625" upper="2.9670597283903604" effort="100" velocity="4.0"/>
  </joint>
  <link name="puma_link_4">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.82"/>
      <inertia ixx="0.0082" ixy="0" ixz="0" iyy="0.0082" iyz="0" izz="0.0082"/>
    </inertial>
  </link>
  <joint name="puma_joint_5" type="revolute">
    <parent link="puma_link_4"/>
    <child link="puma_link_5"/>
    <origin xyz="0 0 0.4318" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7453292519943295" upper="1.7453292519943295" effort="100" velocity="4.0"/>
  </joint>
  <link name="puma_link_5">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.34"/>
      <inertia ixx="0.0034" ixy="0" ixz="0" iyy="0.0034" iyz="0" izz="0.0034"/>
    </inertial>
  </link>
  <joint name="puma_joint_6" type="revolute">
    <parent link="puma_link_5"/>
    <child link="puma_link_6"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.642575810304916" upper="4.642575810304916" effort="100" velocity="4.0"/>
  </joint>
  <link name="puma_link_6">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.09"/>
      <inertia ixx="0.0009" ixy="0" ixz="0" iyy="0.0009" iyz="0" izz="0.0009"/>
    </inertial>
  </link>
  <joint name="puma_flange_joint" type="fixed">
    <parent link="puma_link_6"/>
    <child link="puma_flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="puma_flange">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.01"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
  </link>
</robot>
