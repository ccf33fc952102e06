<?xml version="1.0"?>
<!-- KUKA youBot, kinematics only: the holonomic base as three joints (x, y, yaw: the planar
     motion its mecanum wheels give) carrying the 5-DOF arm, with the offsets of jservo's
     `youbot` model (the maker's chain, mas-group youbot_description: the arm plate at
     (0.143, 0, 0.046) on base_link and joint 1 0.024 m ahead of it, so joint 1 0.167 m ahead
     of and 0.046 m above base_link; joint 2 0.033 m out and 0.115 m up (0.096 + 0.019), links
     0.155 and 0.135 m, tip 0.130 m past joint 4 and 0.002 m off its axis). Arm zero = candle (the arm straight up), as in jservo's
     q; the maker's description counts from the folded pose. Limits and speeds as in
     docs/youbot.md; the base's translations get a room-sized +-1000 m (URDF has no unlimited
     prismatic joint). -->
<robot name="youbot">
  <link name="odom"/>
  <link name="base_x_link"/>
  <link name="base_y_link"/>
  <link name="base_link"/>
  <link name="arm_link_0"/>
  <link name="arm_link_1"/>
  <link name="arm_link_2"/>
  <link name="arm_link_3"/>
  <link name="arm_link_4"/>
  <link name="arm_link_5"/>
  <link name="tip_link"/>
  <joint name="base_x" type="prismatic">
    <parent link="odom"/><child link="base_x_link"/><axis xyz="1 0 0"/>
    <limit lower="-1000" upper="1000" effort="100" velocity="0.8"/>
  </joint>
  <joint name="base_y" type="prismatic">
    <parent link="base_x_link"/><child link="base_y_link"/><axis xyz="0 1 0"/>
    <limit lower="-1000" upper="1000" effort="100" velocity="0.8"/>
  </joint>
  <joint name="base_yaw" type="continuous">
    <parent link="base_y_link"/><child link="base_link"/><axis xyz="0 0 1"/>
    <limit effort="100" velocity="1.5"/>
  </joint>
  <joint name="arm_joint_0" type="fixed">
    <parent link="base_link"/><child link="arm_link_0"/>
    <origin xyz="0.167 0 0.046" rpy="0 0 0"/>
  </joint>
  <joint name="arm_joint_1" type="revolute">
    <parent link="arm_link_0"/><child link="arm_link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9321531433504737" upper="2.9670597283903604" effort="10" velocity="1.5707963267948966"/>
  </joint>
  <joint name="arm_joint_2" type="revolute">
    <parent link="arm_link_1"/><child link="arm_link_2"/>
    <origin xyz="0.033 0 0.115" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.1344640137963142" upper="1.5707963267948966" effort="10" velocity="1.5707963267948966"/>
  </joint>
  <joint name="arm_joint_3" type="revolute">
    <parent link="arm_link_2"/><child link="arm_link_3"/>
    <origin xyz="0 0 0.155" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.6354471705114375" upper="2.548180707911721" effort="10" velocity="1.5707963267948966"/>
  </joint>
  <joint name="arm_joint_4" type="revolute">
    <parent link="arm_link_3"/><child link="arm_link_4"/>
    <origin xyz="0 0 0.135" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.7889624832941877" upper="1.7889624832941877" effort="10" velocity="1.5707963267948966"/>
  </joint>
  <joint name="arm_joint_5" type="revolute">
    <parent link="arm_link_4"/><child link="arm_link_5"/>
    <origin xyz="-0.002 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.923426497090502" upper="2.923426497090502" effort="10" velocity="1.5707963267948966"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="arm_link_5"/><child link="tip_link"/>
    <origin xyz="0 0 0.130" rpy="0 0 0"/>
  </joint>
</robot>
