<?xml version="1.0"?>
<!-- ABB IRB 910SC-class SCARA (0.20 m + 0.25 m arms, 0.18 m stroke) with a rotationally
     symmetric tool. Collision geometry only; numbers and sources in README.md. -->
<robot name="irb910sc_sym">
  <link name="base_link">
    <collision name="column">
      <origin xyz="0 0 0.16" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.32"/></geometry>
    </collision>
    <collision name="rear_housing">
      <origin xyz="-0.10 0 0.15" rpy="0 0 0"/>
      <geometry><box size="0.20 0.18 0.30"/></geometry>
    </collision>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.33" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.443461" upper="2.443461" effort="100" velocity="7.85"/>
  </joint>
  <link name="link1">
    <collision name="arm">
      <origin xyz="0.10 0 0.03" rpy="0 0 0"/>
      <geometry><box size="0.20 0.11 0.06"/></geometry>
    </collision>
    <collision name="shoulder_round">
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.06"/></geometry>
    </collision>
    <collision name="elbow_round">
      <origin xyz="0.20 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.06"/></geometry>
    </collision>
  </link>
  <joint name="j2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.20 0 0.06" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.617994" upper="2.617994" effort="100" velocity="7.85"/>
  </joint>
  <link name="link2">
    <collision name="arm">
      <origin xyz="0.125 0 0.04" rpy="0 0 0"/>
      <geometry><box size="0.25 0.09 0.07"/></geometry>
    </collision>
    <collision name="elbow_round">
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.07"/></geometry>
    </collision>
    <collision name="quill_housing">
      <origin xyz="0.25 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.07"/></geometry>
    </collision>
  </link>
  <joint name="j3" type="prismatic">
    <parent link="link2"/><child link="quill"/>
    <origin xyz="0.25 0 -0.13" rpy="0 0 0"/><axis xyz="0 0 -1"/>
    <limit lower="0.0" upper="0.18" effort="100" velocity="1.0"/>
  </joint>
  <link name="quill">
    <collision name="spline_shaft">
      <origin xyz="0 0 0.21" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0125" length="0.42"/></geometry>
    </collision>
  </link>
  <joint name="tool_mount" type="fixed">
    <parent link="quill"/><child link="tool"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool">
    <collision name="suction_tool">
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.08"/></geometry>
    </collision>
  </link>
</robot>
