<?xml version="1.0"?>
<!-- ABB IRB 1100-4/0.58 with a tool bounded by a sphere (systems wd and arm6).
     Zero position: upper arm vertical, forearm horizontal along +x, tool axis along +x.
     Collision geometry only (boxes and spheres); numbers and sources in README.md. -->
<robot name="irb1100_sphere_tool">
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
  <joint name="a4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0.16 0 -0.010" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-4.014257" upper="4.014257" effort="50" velocity="13.96"/>
  </joint>
  <link name="link4">
    <collision name="forearm_tube">
      <origin xyz="0.06 0 0" rpy="0 0 0"/>
      <geometry><box size="0.10 0.07 0.07"/></geometry>
    </collision>
  </link>
  <joint name="a5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0.14 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.181662" upper="2.094395" effort="50" velocity="13.96"/>
  </joint>
  <link name="link5">
    <collision name="wrist">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
  </link>
  <joint name="a6" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0.064 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-6.981317" upper="6.981317" effort="20" velocity="20.94"/>
  </joint>
  <link name="link6"/>
  <joint name="tool_mount" type="fixed">
    <parent link="link6"/><child link="tool"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool">
    <collision name="tool_bounding_sphere">
      <origin xyz="0.06 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
</robot>
