<?xml version="1.0"?>
<!--
  KUKA LBR iiwa 14 R820, kinematics, limits and approximate inertial parameters.

  Where the figures come from (KUKA's public "LBR iiwa 7 R800, LBR iiwa 14 R820 Specifications"
  data sheet):
    * link lengths from the dimension drawing: base to A2 axis 360 mm, A2 to A4 420 mm,
      A4 to A6 400 mm, A6 to flange 126 mm (0.1575 + 0.2025, 0.2045 + 0.2155, 0.1845 + 0.2155,
      0.081 + 0.045 m; the split inside each span places each roll axis' frame as in the
      public iiwa description packages). Straight-up flange height 1.306 m; reach 820 mm.
    * axis ranges: A1, A3, A5 +-170 deg; A2, A4, A6 +-120 deg; A7 +-175 deg.
    * maximum axis speeds (iiwa 14): 85, 85, 100, 75, 130, 135, 135 deg/s.
    * maximum torques (iiwa 14): 320, 320, 176, 176, 110, 40, 40 Nm.
    * total mass about 29.9 kg; the data sheet gives no per-link masses, so the link masses
      below (base 5 kg, then 4, 4, 3, 2.7, 1.7, 1.8, 0.3 kg) are estimates that follow the public
      description packages, with inertias of solid cylinders of radius 6 cm. They are not
      identified parameters: fine for kinematics and rough dynamics, not for torque control.
  Geometry is simple cylinders. All joint frames are parallel at q = 0 (arm straight up);
  roll axes are z, pitch axes alternate +y / -y / +y.
-->
<robot name="iiwa14">
  <link name="iiwa_link_0">
    <inertial>
      <origin xyz="0 0 0.07875" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="0.014836" ixy="0" ixz="0" iyy="0.014836" iyz="0" izz="0.009000"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.07875" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.1575"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.07875" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.1575"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_1" type="revolute">
    <!-- A1: range +-170 deg, speed 85 deg/s, torque 320 Nm -->
    <parent link="iiwa_link_0"/>
    <child link="iiwa_link_1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" velocity="1.483530" effort="320"/>
  </joint>
  <link name="iiwa_link_1">
    <inertial>
      <origin xyz="0 0 0.10125" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.017269" ixy="0" ixz="0" iyy="0.017269" iyz="0" izz="0.007200"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.10125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2025"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.10125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2025"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_2" type="revolute">
    <!-- A2: range +-120 deg, speed 85 deg/s, torque 320 Nm -->
    <parent link="iiwa_link_1"/>
    <child link="iiwa_link_2"/>
    <origin xyz="0 0 0.2025" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094395" upper="2.094395" velocity="1.483530" effort="320"/>
  </joint>
  <link name="iiwa_link_2">
    <inertial>
      <origin xyz="0 0 0.10225" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.017540" ixy="0" ixz="0" iyy="0.017540" iyz="0" izz="0.007200"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.10225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2045"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.10225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2045"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_3" type="revolute">
    <!-- A3: range +-170 deg, speed 100 deg/s, torque 176 Nm -->
    <parent link="iiwa_link_2"/>
    <child link="iiwa_link_3"/>
    <origin xyz="0 0 0.2045" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" velocity="1.745329" effort="176"/>
  </joint>
  <link name="iiwa_link_3">
    <inertial>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.014310" ixy="0" ixz="0" iyy="0.014310" iyz="0" izz="0.005400"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2155"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2155"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_4" type="revolute">
    <!-- A4: range +-120 deg, speed 75 deg/s, torque 176 Nm -->
    <parent link="iiwa_link_3"/>
    <child link="iiwa_link_4"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.094395" upper="2.094395" velocity="1.308997" effort="176"/>
  </joint>
  <link name="iiwa_link_4">
    <inertial>
      <origin xyz="0 0 0.09225" rpy="0 0 0"/>
      <mass value="2.7"/>
      <inertia ixx="0.010089" ixy="0" ixz="0" iyy="0.010089" iyz="0" izz="0.004860"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.09225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.1845"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.09225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.1845"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_5" type="revolute">
    <!-- A5: range +-170 deg, speed 130 deg/s, torque 110 Nm -->
    <parent link="iiwa_link_4"/>
    <child link="iiwa_link_5"/>
    <origin xyz="0 0 0.1845" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" velocity="2.268928" effort="110"/>
  </joint>
  <link name="iiwa_link_5">
    <inertial>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <mass value="1.7"/>
      <inertia ixx="0.008109" ixy="0" ixz="0" iyy="0.008109" iyz="0" izz="0.003060"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2155"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2155"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_6" type="revolute">
    <!-- A6: range +-120 deg, speed 135 deg/s, torque 40 Nm -->
    <parent link="iiwa_link_5"/>
    <child link="iiwa_link_6"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094395" upper="2.094395" velocity="2.356194" effort="40"/>
  </joint>
  <link name="iiwa_link_6">
    <inertial>
      <origin xyz="0 0 0.04050" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.002604" ixy="0" ixz="0" iyy="0.002604" iyz="0" izz="0.003240"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.04050" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.081"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.04050" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.081"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_7" type="revolute">
    <!-- A7: range +-175 deg, speed 135 deg/s, torque 40 Nm -->
    <parent link="iiwa_link_6"/>
    <child link="iiwa_link_7"/>
    <origin xyz="0 0 0.081" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.356194" effort="40"/>
  </joint>
  <link name="iiwa_link_7">
    <inertial>
      <origin xyz="0 0 0.02250" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000321" ixy="0" ixz="0" iyy="0.000321" iyz="0" izz="0.000540"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.02250" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.045"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0.02250" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.045"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_ee" type="fixed">
    <!-- media flange: 45 mm beyond the A7 frame -->
    <parent link="iiwa_link_7"/>
    <child link="iiwa_link_ee"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
  </joint>
  <link name="iiwa_link_ee"/>
</robot>
