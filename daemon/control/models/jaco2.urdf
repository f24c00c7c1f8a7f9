<?xml version="1.0"?>
<!-- Kinova Jaco 2, 6-DOF spherical wrist (j2s6s200), kinematics only.
     Written by the bodylink project from the joint table of Kinova's Jaco 2 description
     (origins, axes, position and velocity limits). No meshes or inertias. -->
<robot name="jaco2">
  <link name="base"/>
  <link name="j2s6s200_link_base"/>
  <link name="j2s6s200_link_1"/>
  <link name="j2s6s200_link_2"/>
  <link name="j2s6s200_link_3"/>
  <link name="j2s6s200_link_4"/>
  <link name="j2s6s200_link_5"/>
  <link name="j2s6s200_link_6"/>
  <link name="end_effector"/>

  <joint name="mounting" type="fixed">
    <parent link="base"/><child link="j2s6s200_link_base"/>
    <origin xyz="0 0 0" rpy="0 0 1.5707963267948966"/>
  </joint>
  <joint name="joint_1" type="continuous">
    <parent link="j2s6s200_link_base"/><child link="j2s6s200_link_1"/>
    <origin xyz="0 0 0.15675" rpy="0 3.141592653589793 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="40" velocity="0.6283"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="j2s6s200_link_1"/><child link="j2s6s200_link_2"/>
    <origin xyz="0 0.0016 -0.11875" rpy="-1.5707963267948966 0 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.8203" upper="5.4629" effort="80" velocity="0.6283"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <parent link="j2s6s200_link_2"/><child link="j2s6s200_link_3"/>
    <origin xyz="0 -0.410 0" rpy="0 3.141592653589793 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.3316" upper="5.9516" effort="40" velocity="0.6283"/>
  </joint>
  <joint name="joint_4" type="continuous">
    <parent link="j2s6s200_link_3"/><child link="j2s6s200_link_4"/>
    <origin xyz="0 0.2073 -0.0114" rpy="-1.5707963267948966 0 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit effort="20" velocity="0.8378"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="j2s6s200_link_4"/><child link="j2s6s200_link_5"/>
    <origin xyz="0 0 -0.10375" rpy="1.5707963267948966 0 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.5236" upper="5.7596" effort="20" velocity="0.8378"/>
  </joint>
  <joint name="joint_6" type="continuous">
    <parent link="j2s6s200_link_5"/><child link="j2s6s200_link_6"/>
    <origin xyz="0 0.10375 0" rpy="-1.5707963267948966 0 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit effort="20" velocity="0.8378"/>
  </joint>
  <joint name="end_effector_joint" type="fixed">
    <parent link="j2s6s200_link_6"/><child link="end_effector"/>
    <origin xyz="0 0 -0.1600" rpy="3.141592653589793 1.5707963267948966 0"/>
  </joint>
</robot>
