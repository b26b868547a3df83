<?xml version="1.0"?>
<!--
  RealMan RM65-B with a six-axis F/T sensor and a linear neck ultrasound probe at the flange.

  Sources and estimates (see also ../../shared/reference/facts.md):
  - Joint origins: the vendor ROS URDF (xyz m / rpy rad), all revolute about local z. The vendor
    file rounds pi/2 to 1.5708; that rounding moves the flange by ~1e-5 m against the vendor's own
    modified-DH kinematics, so the angles here are written to full double precision. With that,
    every link frame Link1..Link6 coincides with the modified-DH frame of the same index, and the
    chain reproduces the DH table (a, alpha, d, offset) exactly; robot_models' tests check this.
  - Joint limits and maximum speeds: vendor datasheet (deg, deg/s) converted to rad, rad/s.
  - URDF 1.0, standard geometry only, so that urdfdom (check_urdf, RViz, MoveIt), Pinocchio and
    MuJoCo load this file as it is; robot_models' and the repository's interop tests run them.
  - Joint effort (N m): 60, 60, 30, 10, 10, 10 for joint1..joint6, the vendor's own figures from
    its ROS description (RealManRobot/ros2_rm_robot, rm_description/urdf/rm_65.urdf). The twin
    drives the joints kinematically (servo position control), so it reads no effort limit.
  - Joint acceleration lives in `<sonotwin:limits acceleration="rad/s^2"/>` inside each joint, in
    the XML namespace `urn:sonotwin:urdf-extensions:1` declared on <robot>; URDF 1.0 has no
    acceleration limit and other parsers skip elements they do not know. robot_models reads it
    (a URDF 1.2 `<limit acceleration>` in other files is still accepted). The datasheet gives
    "100" in the controller's default units. RealMan's joint-parameter commands use RPM for
    speed and RPM/s for acceleration (and require acceleration/speed >= 1.5), so 100 is read as
    100 RPM/s = 600 deg/s^2 = 10.472 rad/s^2. This is an interpretation, not a measured value.
  - Link masses and centres of mass (mm in the vendor table, m here) for Link1..Link6: the vendor's
    RM65 dynamics table. Link6 is 0.107 kg there (facts.md lists 0.104; the vendor table wins).
    The base mass 1.862 kg is from facts.md; its centre of mass is estimated.
  - Inertias: the vendor table gives inertia about each link-frame origin (kg mm^2); the diagonal
    terms were shifted to the centre of mass with the parallel-axis theorem and the products of
    inertia neglected (they are small and the table's flattened text makes them ambiguous).
    Link6 izz, the base, the F/T sensor and the probe are ESTIMATED from their primitive shapes
    (solid cylinders and boxes of the stated mass). The twin drives links kinematically, so arm
    inertias only matter to future dynamic models; the tool's mass and centre of mass (the part
    after the sensor's measuring frame) drive the F/T gravity and inertia terms.
  - Tool stack (ESTIMATED, not vendor data): a 0.2 kg, 32 mm, 70 mm-diameter six-axis F/T sensor
    split into a flange-side half (ft_sensor_body) and a tool-side half (ft_sensor_tool_flange)
    around the measuring frame `sensor` at the sensor's mid-plane; a probe clamp (0.1 kg) and an
    L11-5-class linear probe (0.2 kg) whose face centre is the TCP frame `probe`:
    +z along the beam (away from the flange), +x along the 38.4 mm array, +y elevation.
  - Geometry: collision and visual primitives (cylinders, spheres, boxes) sized from the
    datasheet's 107 mm base and typical RM65 joint-module diameters; no meshes are shipped.
    A capsule (the links' collision shape in the twin) is written as its exact union: a cylinder
    named N (radius r, length L along its local z) followed by two spheres of radius r named
    N_cap0 and N_cap1 at the cylinder's -z and +z end centres. robot_models joins each such
    triple back into one capsule (radius r, cylindrical part L), so the twin's rapier and MuJoCo
    collision shapes are capsules as before; a triple whose spheres do not sit on the ends with
    the cylinder's radius is refused.
-->
<robot name="rm65b_ft_probe" xmlns:sonotwin="urn:sonotwin:urdf-extensions:1">
  <material name="arm_white"><color rgba="0.92 0.92 0.92 1"/></material>
  <material name="joint_grey"><color rgba="0.35 0.35 0.38 1"/></material>
  <material name="sensor_blue"><color rgba="0.20 0.35 0.70 1"/></material>
  <material name="probe_black"><color rgba="0.10 0.10 0.10 1"/></material>
  <material name="lens_amber"><color rgba="0.85 0.60 0.20 1"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.085" rpy="0 0 0"/>
      <mass value="1.862"/>
      <inertia ixx="0.0058167" ixy="0" ixz="0" iyy="0.0058167" iyz="0" izz="0.0026648"/>
    </inertial>
    <visual name="base_column">
      <origin xyz="0 0 0.085" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0535" length="0.17"/></geometry>
      <material name="arm_white"/>
    </visual>
    <collision name="base_column">
      <origin xyz="0 0 0.085" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0535" length="0.17"/></geometry>
    </collision>
  </link>

  <link name="Link1">
    <inertial>
      <origin xyz="0.000491 0.007803 -0.010744" rpy="0 0 0"/>
      <mass value="1.51"/>
      <inertia ixx="0.0026622" ixy="0" ixz="0" iyy="0.0023317" iyz="0" izz="0.0016637"/>
    </inertial>
    <visual name="shoulder_column">
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.06"/></geometry>
      <material name="arm_white"/>
    </visual>
    <visual name="shoulder_joint">
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.05"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <visual name="shoulder_joint_cap0">
      <origin xyz="0 0.025 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.045"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <visual name="shoulder_joint_cap1">
      <origin xyz="0 -0.025 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.045"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <collision name="shoulder_column">
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.06"/></geometry>
    </collision>
    <collision name="shoulder_joint">
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.05"/></geometry>
    </collision>
    <collision name="shoulder_joint_cap0">
      <origin xyz="0 0.025 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.045"/></geometry>
    </collision>
    <collision name="shoulder_joint_cap1">
      <origin xyz="0 -0.025 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.045"/></geometry>
    </collision>
  </link>

  <link name="Link2">
    <inertial>
      <origin xyz="0.183722 0.000103 -0.001665" rpy="0 0 0"/>
      <mass value="1.653"/>
      <inertia ixx="0.0017070" ixy="0" ixz="0" iyy="0.014715" iyz="0" izz="0.014241"/>
    </inertial>
    <visual name="upper_arm">
      <origin xyz="0.128 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.256"/></geometry>
      <material name="arm_white"/>
    </visual>
    <visual name="upper_arm_cap0">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
      <material name="arm_white"/>
    </visual>
    <visual name="upper_arm_cap1">
      <origin xyz="0.256 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
      <material name="arm_white"/>
    </visual>
    <collision name="upper_arm">
      <origin xyz="0.128 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.256"/></geometry>
    </collision>
    <collision name="upper_arm_cap0">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
    <collision name="upper_arm_cap1">
      <origin xyz="0.256 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.04"/></geometry>
    </collision>
  </link>

  <link name="Link3">
    <inertial>
      <origin xyz="0.000029 -0.090105 0.004039" rpy="0 0 0"/>
      <mass value="0.726"/>
      <inertia ixx="0.0013537" ixy="0" ixz="0" iyy="0.0023600" iyz="0" izz="0.0013344"/>
    </inertial>
    <visual name="forearm">
      <origin xyz="0 -0.105 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.035" length="0.21"/></geometry>
      <material name="arm_white"/>
    </visual>
    <visual name="forearm_cap0">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.035"/></geometry>
      <material name="arm_white"/>
    </visual>
    <visual name="forearm_cap1">
      <origin xyz="0 -0.21 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.035"/></geometry>
      <material name="arm_white"/>
    </visual>
    <collision name="forearm">
      <origin xyz="0 -0.105 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.035" length="0.21"/></geometry>
    </collision>
    <collision name="forearm_cap0">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.035"/></geometry>
    </collision>
    <collision name="forearm_cap1">
      <origin xyz="0 -0.21 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.035"/></geometry>
    </collision>
  </link>

  <link name="Link4">
    <inertial>
      <origin xyz="0.000007 -0.009486 -0.008041" rpy="0 0 0"/>
      <mass value="0.671"/>
      <inertia ixx="0.00069025" ixy="0" ixz="0" iyy="0.00055285" iyz="0" izz="0.00042585"/>
    </inertial>
    <visual name="wrist1_joint">
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.033" length="0.05"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <visual name="wrist1_joint_cap0">
      <origin xyz="0 0.025 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.033"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <visual name="wrist1_joint_cap1">
      <origin xyz="0 -0.025 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.033"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <collision name="wrist1_joint">
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.033" length="0.05"/></geometry>
    </collision>
    <collision name="wrist1_joint_cap0">
      <origin xyz="0 0.025 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.033"/></geometry>
    </collision>
    <collision name="wrist1_joint_cap1">
      <origin xyz="0 -0.025 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.033"/></geometry>
    </collision>
  </link>

  <link name="Link5">
    <inertial>
      <origin xyz="0.000032 -0.083769 0.002326" rpy="0 0 0"/>
      <mass value="0.647"/>
      <inertia ixx="0.00083195" ixy="0" ixz="0" iyy="0.00028176" iyz="0" izz="0.00081884"/>
    </inertial>
    <visual name="wrist2">
      <origin xyz="0 -0.06 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.032" length="0.09"/></geometry>
      <material name="arm_white"/>
    </visual>
    <visual name="wrist2_cap0">
      <origin xyz="0 -0.015 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.032"/></geometry>
      <material name="arm_white"/>
    </visual>
    <visual name="wrist2_cap1">
      <origin xyz="0 -0.105 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.032"/></geometry>
      <material name="arm_white"/>
    </visual>
    <collision name="wrist2">
      <origin xyz="0 -0.06 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.032" length="0.09"/></geometry>
    </collision>
    <collision name="wrist2_cap0">
      <origin xyz="0 -0.015 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.032"/></geometry>
    </collision>
    <collision name="wrist2_cap1">
      <origin xyz="0 -0.105 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.032"/></geometry>
    </collision>
  </link>

  <link name="Link6">
    <inertial>
      <origin xyz="-0.000506 0.000255 -0.010801" rpy="0 0 0"/>
      <mass value="0.107"/>
      <inertia ixx="0.000038428" ixy="0" ixz="0" iyy="0.00003491" iyz="0" izz="0.000055"/>
    </inertial>
    <visual name="flange_disc">
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.02"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <collision name="flange_disc">
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.02"/></geometry>
    </collision>
  </link>

  <!-- The vendor's end frame, what its forward kinematics return at zero tool. -->
  <link name="flange"/>

  <!-- F/T sensor, flange-side half: not measured by the sensor. -->
  <link name="ft_sensor_body">
    <inertial>
      <origin xyz="0 0 0.008" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.000032758" ixy="0" ixz="0" iyy="0.000032758" iyz="0" izz="0.00006125"/>
    </inertial>
    <visual name="ft_body">
      <origin xyz="0 0 0.008" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.016"/></geometry>
      <material name="sensor_blue"/>
    </visual>
    <collision name="ft_body">
      <origin xyz="0 0 0.008" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.016"/></geometry>
    </collision>
  </link>

  <!-- The sensor's measuring frame (massless); everything below it is the measured tool. -->
  <link name="sensor"/>

  <!-- F/T sensor, tool-side half: part of the measured tool. -->
  <link name="ft_sensor_tool_flange">
    <inertial>
      <origin xyz="0 0 0.008" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.000032758" ixy="0" ixz="0" iyy="0.000032758" iyz="0" izz="0.00006125"/>
    </inertial>
    <visual name="ft_tool_flange">
      <origin xyz="0 0 0.008" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.016"/></geometry>
      <material name="sensor_blue"/>
    </visual>
    <collision name="ft_tool_flange">
      <origin xyz="0 0 0.008" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.016"/></geometry>
    </collision>
  </link>

  <!-- Probe clamp (0.1 kg) and linear probe housing (0.2 kg), ESTIMATED. -->
  <link name="probe_body">
    <inertial>
      <origin xyz="0 0 0.056667" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0005914" ixy="0" ixz="0" iyy="0.0006384" iyz="0" izz="0.0000898"/>
    </inertial>
    <visual name="probe_clamp">
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <geometry><box size="0.06 0.04 0.02"/></geometry>
      <material name="joint_grey"/>
    </visual>
    <visual name="probe_housing">
      <origin xyz="0 0 0.079" rpy="0 0 0"/>
      <geometry><box size="0.048 0.022 0.118"/></geometry>
      <material name="probe_black"/>
    </visual>
    <visual name="probe_face">
      <origin xyz="0 0 0.139" rpy="0 0 0"/>
      <geometry><box size="0.044 0.01 0.002"/></geometry>
      <material name="lens_amber"/>
    </visual>
    <collision name="probe_clamp">
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <geometry><box size="0.06 0.04 0.02"/></geometry>
    </collision>
    <collision name="probe_housing">
      <origin xyz="0 0 0.079" rpy="0 0 0"/>
      <geometry><box size="0.048 0.022 0.118"/></geometry>
    </collision>
    <!-- The acoustic lens: its outer face (z = 0.14) is the TCP plane; the contact models read
         its footprint (x along the array, y elevation) from this element by name. -->
    <collision name="probe_face">
      <origin xyz="0 0 0.139" rpy="0 0 0"/>
      <geometry><box size="0.044 0.01 0.002"/></geometry>
    </collision>
  </link>

  <!-- The TCP: centre of the probe face; +z along the beam, +x along the array. -->
  <link name="probe"/>

  <joint name="joint1" type="revolute">
    <origin xyz="0 0 0.2405" rpy="0 0 0"/>
    <parent link="base_link"/>
    <child link="Link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1066860685499065" upper="3.1066860685499065" effort="60" velocity="3.141592653589793"/>
    <sonotwin:limits acceleration="10.471975511965978"/>
  </joint>
  <joint name="joint2" type="revolute">
    <origin xyz="0 0 0" rpy="1.5707963267948966 -1.5707963267948966 0"/>
    <parent link="Link1"/>
    <child link="Link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.2689280275926285" upper="2.2689280275926285" effort="60" velocity="3.141592653589793"/>
    <sonotwin:limits acceleration="10.471975511965978"/>
  </joint>
  <joint name="joint3" type="revolute">
    <origin xyz="0.256 0 0" rpy="0 0 1.5707963267948966"/>
    <parent link="Link2"/>
    <child link="Link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.356194490192345" upper="2.356194490192345" effort="30" velocity="3.9269908169872414"/>
    <sonotwin:limits acceleration="10.471975511965978"/>
  </joint>
  <joint name="joint4" type="revolute">
    <origin xyz="0 -0.21 0" rpy="1.5707963267948966 0 0"/>
    <parent link="Link3"/>
    <child link="Link4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1066860685499065" upper="3.1066860685499065" effort="10" velocity="3.9269908169872414"/>
    <sonotwin:limits acceleration="10.471975511965978"/>
  </joint>
  <joint name="joint5" type="revolute">
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <parent link="Link4"/>
    <child link="Link5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.234021442552742" upper="2.234021442552742" effort="10" velocity="3.9269908169872414"/>
    <sonotwin:limits acceleration="10.471975511965978"/>
  </joint>
  <joint name="joint6" type="revolute">
    <origin xyz="0 -0.144 0" rpy="1.5707963267948966 0 0"/>
    <parent link="Link5"/>
    <child link="Link6"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="10" velocity="3.9269908169872414"/>
    <sonotwin:limits acceleration="10.471975511965978"/>
  </joint>

  <joint name="flange_frame" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="Link6"/>
    <child link="flange"/>
  </joint>
  <joint name="ft_mount" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="flange"/>
    <child link="ft_sensor_body"/>
  </joint>
  <joint name="ft_measuring_frame" type="fixed">
    <origin xyz="0 0 0.016" rpy="0 0 0"/>
    <parent link="ft_sensor_body"/>
    <child link="sensor"/>
  </joint>
  <joint name="ft_tool_side" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="sensor"/>
    <child link="ft_sensor_tool_flange"/>
  </joint>
  <joint name="probe_mount" type="fixed">
    <origin xyz="0 0 0.016" rpy="0 0 0"/>
    <parent link="ft_sensor_tool_flange"/>
    <child link="probe_body"/>
  </joint>
  <joint name="probe_tcp" type="fixed">
    <origin xyz="0 0 0.14" rpy="0 0 0"/>
    <parent link="probe_body"/>
    <child link="probe"/>
  </joint>
</robot>
