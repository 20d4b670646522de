<?xml version="1.0"?>
<robot name="planar20">
  <link name="base"/>
  <link name="link0">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j0" type="revolute">
    <parent link="base"/>
    <child link="link0"/>
    <origin xyz="0.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j1" type="revolute">
    <parent link="link0"/>
    <child link="link1"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link4">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link5">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link6">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link7">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j7" type="revolute">
    <parent link="link6"/>
    <child link="link7"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link8">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j8" type="revolute">
    <parent link="link7"/>
    <child link="link8"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link9">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j9" type="revolute">
    <parent link="link8"/>
    <child link="link9"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link10">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j10" type="revolute">
    <parent link="link9"/>
    <child link="link10"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link11">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j11" type="revolute">
    <parent link="link10"/>
    <child link="link11"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link12">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j12" type="revolute">
    <parent link="link11"/>
    <child link="link12"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link13">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j13" type="revolute">
    <parent link="link12"/>
    <child link="link13"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link14">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j14" type="revolute">
    <parent link="link13"/>
    <child link="link14"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link15">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j15" type="revolute">
    <parent link="link14"/>
    <child link="link15"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link16">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j16" type="revolute">
    <parent link="link15"/>
    <child link="link16"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link17">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j17" type="revolute">
    <parent link="link16"/>
    <child link="link17"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link18">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j18" type="revolute">
    <parent link="link17"/>
    <child link="link18"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="link19">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="0.0020833333333333333" iyz="0" izz="0.0020833333333333333"/>
    </inertial>
  </link>
  <joint name="j19" type="revolute">
    <parent link="link18"/>
    <child link="link19"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="2.0" effort="10.0"/>
  </joint>
  <link name="tip"/>
  <joint name="tip_joint" type="fixed">
    <parent link="link19"/>
    <child link="tip"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
  </joint>
</robot>
