<?xml version="1.0"?>
<!-- ABB IRB 1100-4/0.58, axes 1-3, with the wrist (links 4-6) and the tool bounded by one
     sphere about the wrist centre (system ws): irb1100_sphere_tool.urdf up to link3, then
     the sphere. Zero position: upper arm vertical, forearm horizontal along +x.
     Collision geometry only (boxes and spheres); numbers and sources in README.md. -->
<robot name="irb1100_wrist_sphere">
  <link name="base_link">
    <collision name="foot">
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><box size="0.20 0.20 0.12"/></geometry>
    </collision>
  </link>
  <joint name="a1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-4.014257" upper="4.014257" effort="100" velocity="8.73"/>
  </joint>
  <link name="link1">
    <collision name="turret">
      <origin xyz="0 0 0.19" rpy="0 0 0"/>
      <geometry><box size="0.16 0.16 0.14"/></geometry>
    </collision>
    <collision name="shoulder_housing">
      <origin xyz="0 0 0.327" rpy="0 0 0"/>
      <geometry><box size="0.12 0.18 0.12"/></geometry>
    </collision>
  </link>
  <joint name="a2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.327" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.007129" upper="1.972222" effort="100" velocity="8.73"/>
  </joint>
  <link name="link2">
    <collision name="upper_arm">
      <origin xyz="0 0 0.14" rpy="0 0 0"/>
      <geometry><box size="0.08 0.10 0.28"/></geometry>
    </collision>
  </link>
  <joint name="a3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0 0 0.280" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.577925" upper="0.959931" effort="100" velocity="8.73"/>
  </joint>
  <link name="link3">
    <collision name="elbow_housing">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.11 0.12 0.11"/></geometry>
    </collision>
    <collision name="forearm_root">
      <origin xyz="0.10 0 -0.010" rpy="0 0 0"/>
      <geometry><box size="0.12 0.08 0.08"/></geometry>
    </collision>
  </link>
  <joint name="wrist_mount" type="fixed">
    <parent link="link3"/><child link="wrist_bound"/>
    <origin xyz="0.30 0 -0.010" rpy="0 0 0"/>
  </joint>
  <link name="wrist_bound">
    <collision name="wrist_and_tool_bounding_sphere">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.185"/></geometry>
    </collision>
  </link>
</robot>
