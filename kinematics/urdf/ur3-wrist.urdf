<?xml version="1.0"?>
<!-- 9-DOF: UR3 (standard DH, SPEC 3) + the same 3-DOF instrument. Tip: tool_tip. -->
<robot name="ur3-wrist">
  <link name="ur3_base"/>
  <link name="ur3_link1"/>
  <joint name="ur3_joint1" type="revolute">
    <parent link="ur3_base"/>
    <child link="ur3_link1"/>
    <origin xyz="0.0 0.0 0.1519" rpy="0.0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28318530718" upper="6.28318530718" velocity="3.141592653589793" effort="56"/>
  </joint>
  <link name="ur3_link2"/>
  <joint name="ur3_joint2" type="revolute">
    <parent link="ur3_link1"/>
    <child link="ur3_link2"/>
    <origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28318530718" upper="6.28318530718" velocity="3.141592653589793" effort="56"/>
  </joint>
  <link name="ur3_link3"/>
  <joint name="ur3_joint3" type="revolute">
    <parent link="ur3_link2"/>
    <child link="ur3_link3"/>
    <origin xyz="-0.24365 0.0 0.0" rpy="0.0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28318530718" upper="6.28318530718" velocity="3.141592653589793" effort="28"/>
  </joint>
  <link name="ur3_link4"/>
  <joint name="ur3_joint4" type="revolute">
    <parent link="ur3_link3"/>
    <child link="ur3_link4"/>
    <origin xyz="-0.21325 0.0 0.11235" rpy="0.0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28318530718" upper="6.28318530718" velocity="6.28318530718" effort="12"/>
  </joint>
  <link name="ur3_link5"/>
  <joint name="ur3_joint5" type="revolute">
    <parent link="ur3_link4"/>
    <child link="ur3_link5"/>
    <origin xyz="0.0 -0.08535 0.0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28318530718" upper="6.28318530718" velocity="6.28318530718" effort="12"/>
  </joint>
  <link name="ur3_link6"/>
  <joint name="ur3_joint6" type="revolute">
    <parent link="ur3_link5"/>
    <child link="ur3_link6"/>
    <origin xyz="0.0 0.0819 0.0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.28318530718" upper="6.28318530718" velocity="6.28318530718" effort="12"/>
  </joint>
  <link name="ur3_flange"/>
  <joint name="ur3_flange_joint" type="fixed">
    <parent link="ur3_link6"/>
    <child link="ur3_flange"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="instrument_shaft"/>
  <joint name="instrument_roll" type="revolute">
    <parent link="ur3_flange"/>
    <child link="instrument_shaft"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.3561" upper="2.3561" velocity="3.0" effort="0.39"/>
  </joint>
  <link name="instrument_wrist"/>
  <joint name="instrument_pitch" type="revolute">
    <parent link="instrument_shaft"/>
    <child link="instrument_wrist"/>
    <origin xyz="0 0 0.4162" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="1.5708" velocity="3.0" effort="0.39"/>
  </joint>
  <link name="instrument_jaw"/>
  <joint name="instrument_yaw" type="revolute">
    <parent link="instrument_wrist"/>
    <child link="instrument_jaw"/>
    <origin xyz="0 0 0.0091" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.5708" upper="1.5708" velocity="3.0" effort="0.39"/>
  </joint>
  <link name="tool_tip"/>
  <joint name="tool_tip_joint" type="fixed">
    <parent link="instrument_jaw"/>
    <child link="tool_tip"/>
    <origin xyz="0 0 0.0102" rpy="0 0 0"/>
  </joint>
</robot>
