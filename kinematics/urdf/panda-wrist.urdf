<?xml version="1.0"?>
<!-- 10-DOF: Panda + 3-DOF EndoWrist-like needle driver (dVRK large needle driver lengths). Instrument velocity/effort limits: 3.0 rad/s, 0.39 Nm (XL-320 servo stall torque). Tip: tool_tip. -->
<robot name="panda-wrist">
  <link name="panda_link0"/>
  <link name="panda_link1"/>
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <origin xyz="0.0 0.0 0.333" rpy="0.0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
  </joint>
  <link name="panda_link2"/>
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <origin xyz="0.0 0.0 0.0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" velocity="2.175" effort="87"/>
  </joint>
  <link name="panda_link3"/>
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <origin xyz="0.0 -0.316 0.0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
  </joint>
  <link name="panda_link4"/>
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <origin xyz="0.0825 0.0 0.0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" velocity="2.175" effort="87"/>
  </joint>
  <link name="panda_link5"/>
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0.0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
  </joint>
  <link name="panda_link6"/>
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" velocity="2.61" effort="12"/>
  </joint>
  <link name="panda_link7"/>
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <origin xyz="0.088 0.0 0.0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
  </joint>
  <link name="panda_flange"/>
  <joint name="panda_flange_joint" type="fixed">
    <parent link="panda_link7"/>
    <child link="panda_flange"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>
  <link name="instrument_shaft"/>
  <joint name="instrument_roll" type="revolute">
    <parent link="panda_flange"/>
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
