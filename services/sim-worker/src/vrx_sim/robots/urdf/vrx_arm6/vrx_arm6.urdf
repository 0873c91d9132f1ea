<?xml version="1.0"?>
<!-- vrx_arm6: a 6-DoF arm (shoulder pan, shoulder lift, elbow, forearm roll, wrist pitch, tool roll;
     spherical wrist) with a parallel two-finger gripper (two prismatic fingers, 0.2 cm to 8.2 cm apart).
     Primitive geometry only, inertials of the primitives at the stated link masses.
     Shoulder axis 0.25 m above the base, upper arm 0.35 m, forearm 0.35 m to the wrist centre,
     wrist centre to the tool centre point 0.18 m: reach 0.88 m from the shoulder axis.
     A finger is a steel jaw carriage sliding in the hand and a steel pad, 0.5 kg: light fingers let a
     squeezed cube creep out of MuJoCo's soft contacts, and URDF can carry no armature to stiffen them.
     Links: base_link, link1..link6, hand, left_finger, right_finger. URDF has no actuators or sites:
     the robot description (descriptions/vrx_arm6.toml) adds them through MjSpec. -->
<robot name="vrx_arm6">
  <mujoco>
    <!-- keep every link a body: the description names the hand (tcp site, IK collision bodies), which
         MuJoCo would otherwise fuse into link6, as it would fuse base_link into the world -->
    <compiler fusestatic="false" discardvisual="false"/>
  </mujoco>
  <material name="graphite"><color rgba="0.22 0.23 0.25 1"/></material>
  <material name="orange"><color rgba="0.93 0.48 0.13 1"/></material>
  <material name="silver"><color rgba="0.78 0.8 0.82 1"/></material>
  <material name="pad"><color rgba="0.12 0.12 0.12 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="4"/>
      <inertia ixx="9.7333e-03" ixy="0" ixz="0" iyy="9.7333e-03" iyz="0" izz="1.2800e-02"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.1"/></geometry>
      <material name="graphite"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.1"/></geometry>
    </collision>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.10487" rpy="0 0 0"/>
      <mass value="3"/>
      <inertia ixx="1.3258e-02" ixy="0" ixz="0" iyy="1.2161e-02" iyz="0" izz="6.9669e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.12"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.15" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.14"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.15" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.14"/></geometry>
    </collision>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 0.175" rpy="0 0 0"/>
      <mass value="3.5"/>
      <inertia ixx="3.7501e-02" ixy="0" ixz="0" iyy="3.7501e-02" iyz="0" izz="3.5438e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.175" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.35"/></geometry>
      <material name="silver"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.175" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.35"/></geometry>
    </collision>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0 0 0.053782" rpy="0 0 0"/>
      <mass value="2.2"/>
      <inertia ixx="1.1547e-02" ixy="0" ixz="0" iyy="1.1157e-02" iyz="0" izz="2.6073e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.05" length="0.11"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.2"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.05" length="0.11"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.2"/></geometry>
    </collision>
  </link>
  <link name="link4">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="1.1396e-03" ixy="0" ixz="0" iyy="1.1396e-03" iyz="0" izz="6.1250e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.1"/></geometry>
      <material name="silver"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.1"/></geometry>
    </collision>
  </link>
  <link name="link5">
    <inertial>
      <origin xyz="0 0 0.010274" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="9.2460e-04" ixy="0" ixz="0" iyy="7.7414e-04" iyz="0" izz="7.1762e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.0325" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.065"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.09"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.0325" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.065"/></geometry>
    </collision>
  </link>
  <link name="link6">
    <inertial>
      <origin xyz="0 0 0.0125" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="1.0750e-04" ixy="0" ixz="0" iyy="1.0750e-04" iyz="0" izz="1.8375e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.025"/></geometry>
      <material name="graphite"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.025"/></geometry>
    </collision>
  </link>
  <link name="hand">
    <inertial>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="9.7000e-04" ixy="0" ixz="0" iyy="2.5000e-04" iyz="0" izz="9.7000e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <geometry><box size="0.05 0.13 0.05"/></geometry>
      <material name="graphite"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <geometry><box size="0.05 0.13 0.05"/></geometry>
    </collision>
  </link>
  <link name="left_finger">
    <inertial>
      <origin xyz="0 0.010519 0.0028647" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="3.9215e-04" ixy="0" ixz="0" iyy="4.2951e-04" iyz="5.9292e-06" izz="6.7894e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0.011 -0.02" rpy="0 0 0"/>
      <geometry><box size="0.04 0.02 0.04"/></geometry>
      <material name="pad"/>
    </visual>
    <visual>
      <origin xyz="0 0.01 0.0275" rpy="0 0 0"/>
      <geometry><box size="0.03 0.018 0.055"/></geometry>
      <material name="pad"/>
    </visual>
    <collision name="left_jaw">
      <origin xyz="0 0.011 -0.02" rpy="0 0 0"/>
      <geometry><box size="0.04 0.02 0.04"/></geometry>
    </collision>
    <collision name="left_pad">
      <origin xyz="0 0.01 0.0275" rpy="0 0 0"/>
      <geometry><box size="0.03 0.018 0.055"/></geometry>
    </collision>
  </link>
  <link name="right_finger">
    <inertial>
      <origin xyz="0 -0.010519 0.0028647" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="3.9215e-04" ixy="0" ixz="0" iyy="4.2951e-04" iyz="-5.9292e-06" izz="6.7894e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.011 -0.02" rpy="0 0 0"/>
      <geometry><box size="0.04 0.02 0.04"/></geometry>
      <material name="pad"/>
    </visual>
    <visual>
      <origin xyz="0 -0.01 0.0275" rpy="0 0 0"/>
      <geometry><box size="0.03 0.018 0.055"/></geometry>
      <material name="pad"/>
    </visual>
    <collision name="right_jaw">
      <origin xyz="0 -0.011 -0.02" rpy="0 0 0"/>
      <geometry><box size="0.04 0.02 0.04"/></geometry>
    </collision>
    <collision name="right_pad">
      <origin xyz="0 -0.01 0.0275" rpy="0 0 0"/>
      <geometry><box size="0.03 0.018 0.055"/></geometry>
    </collision>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="150" velocity="2"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="150" velocity="2"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 0.35" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="2.6" effort="150" velocity="2"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="28" velocity="2.6"/>
  </joint>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="28" velocity="2.6"/>
  </joint>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0 0 0.065" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="28" velocity="2.6"/>
  </joint>
  <joint name="hand_joint" type="fixed">
    <parent link="link6"/>
    <child link="hand"/>
    <origin xyz="0 0 0.025" rpy="0 0 0"/>
  </joint>
  <joint name="left_finger_joint" type="prismatic">
    <parent link="hand"/>
    <child link="left_finger"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="40" velocity="0.2"/>
  </joint>
  <joint name="right_finger_joint" type="prismatic">
    <parent link="hand"/>
    <child link="right_finger"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" effort="40" velocity="0.2"/>
  </joint>
</robot>
