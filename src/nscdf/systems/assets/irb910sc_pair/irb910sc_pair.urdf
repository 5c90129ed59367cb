<?xml version="1.0"?>
<!-- Two ABB IRB 910SC-class SCARAs sharing a cell (system mr). Robot b stands on a prismatic
     mount along x (joint b_base_offset = the offset p of the obstacle vector) turned by pi to
     face robot a. No tools (small tools and parts are neglected, paper App. B). -->
<robot name="irb910sc_pair">
  <link name="world"/>
  <joint name="a_mount" type="fixed">
    <parent link="world"/><child link="a_base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="a_base_link">
    <collision name="column">
      <origin xyz="0 0 0.16" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.32"/></geometry>
    </collision>
    <collision name="rear_housing">
      <origin xyz="-0.10 0 0.15" rpy="0 0 0"/>
      <geometry><box size="0.20 0.18 0.30"/></geometry>
    </collision>
  </link>
  <joint name="a_j1" type="revolute">
    <parent link="a_base_link"/><child link="a_link1"/>
    <origin xyz="0 0 0.33" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.443461" upper="2.443461" effort="100" velocity="7.85"/>
  </joint>
  <link name="a_link1">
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
  <joint name="a_j2" type="revolute">
    <parent link="a_link1"/><child link="a_link2"/>
    <origin xyz="0.20 0 0.06" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.617994" upper="2.617994" effort="100" velocity="7.85"/>
  </joint>
  <link name="a_link2">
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
  <joint name="a_j3" type="prismatic">
    <parent link="a_link2"/><child link="a_quill"/>
    <origin xyz="0.25 0 -0.13" rpy="0 0 0"/><axis xyz="0 0 -1"/>
    <limit lower="0.0" upper="0.18" effort="100" velocity="1.0"/>
  </joint>
  <link name="a_quill">
    <collision name="spline_shaft">
      <origin xyz="0 0 0.21" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0125" length="0.42"/></geometry>
    </collision>
  </link>
  <joint name="b_base_offset" type="prismatic">
    <parent link="world"/><child link="b_mount"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0.0" upper="2.0" effort="0" velocity="0"/>
  </joint>
  <link name="b_mount"/>
  <joint name="b_yaw" type="fixed">
    <parent link="b_mount"/><child link="b_base_link"/>
    <origin xyz="0 0 0" rpy="0 0 3.141592653589793"/>
  </joint>
  <link name="b_base_link">
    <collision name="column">
      <origin xyz="0 0 0.16" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.32"/></geometry>
    </collision>
    <collision name="rear_housing">
      <origin xyz="-0.10 0 0.15" rpy="0 0 0"/>
      <geometry><box size="0.20 0.18 0.30"/></geometry>
    </collision>
  </link>
  <joint name="b_j1" type="revolute">
    <parent link="b_base_link"/><child link="b_link1"/>
    <origin xyz="0 0 0.33" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.443461" upper="2.443461" effort="100" velocity="7.85"/>
  </joint>
  <link name="b_link1">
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
  <joint name="b_j2" type="revolute">
    <parent link="b_link1"/><child link="b_link2"/>
    <origin xyz="0.20 0 0.06" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.617994" upper="2.617994" effort="100" velocity="7.85"/>
  </joint>
  <link name="b_link2">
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
  <joint name="b_j3" type="prismatic">
    <parent link="b_link2"/><child link="b_quill"/>
    <origin xyz="0.25 0 -0.13" rpy="0 0 0"/><axis xyz="0 0 -1"/>
    <limit lower="0.0" upper="0.18" effort="100" velocity="1.0"/>
  </joint>
  <link name="b_quill">
    <collision name="spline_shaft">
      <origin xyz="0 0 0.21" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0125" length="0.42"/></geometry>
    </collision>
  </link>
</robot>
