<?xml version="1.0"?>
<!--
  diffdrive_ros: the simulated base as a robot description, for robot_state_publisher and RViz.

  base_link (base_frame_id) is on the ground, midway between the wheel contact points: the
  point whose pose base_node publishes as odom -> base_link. Two continuous wheel joints, named
  as base_node names them in joint_states, turn about +y, so a positive joint speed drives that
  wheel forward (joint_states positions and velocities map onto the joints one to one), and a
  caster ball on a fixed joint behind the axle.

  Values come from a base_node parameter file (params_file, default config/base.yaml): wheel
  radius r and separation l (eqs. 1.5-1.6), the mass m and yaw inertia J of the lumped model
  (eq. 2.3), the base frame and the joint names. Every one can be overridden by an argument of
  the same name; the other dimensions (chassis, wheel width, caster) only draw the robot.

  The laser link (scan.frame_id, default base_scan) sits at scan.mount [x, y, yaw] on the base,
  in base_link's plane (z = 0, the plane the 2D scan is cast in), exactly where base_node and
  fleet_node put it on /tf_static; its drawing sits on top of the chassis.

  With footprint_frame_id (e.g. base_footprint, Nav2's and TurtleBot3's REP 105 layout) the
  model gets that link too, the parent of base_link by a fixed identity joint, exactly as
  base_node and fleet_node latch base_footprint -> base_link on /tf_static; empty (the
  default), there is no such link (base_link is then odom's child, and a second parent would
  break the tree).

  The IMU link (imu.frame_id, default imu_link) sits at imu.mount [x, y, yaw] on the base, in
  base_link's plane, where base_node and fleet_node put it on /tf_static when imu.rate > 0 (the
  accelerometer's lever arm is that x, y); its drawing sits on the chassis.

  prefix is put before every link (frame) name, as base_node prefixes its frames under a
  namespace (robot1/ under /robot1); joint names are not frames and stay as joint_states has
  them.

    xacro diffdrive.urdf.xacro prefix:=robot1/ params_file:=../config/dynamic.yaml
-->
<robot xmlns:xacro="http://www.ros.org/wiki/xacro" name="diffdrive">
  <!-- A relative params_file is taken from this file's folder (xacro's rule for load_yaml).
       Its parameters are those under /** or, failing that, under base_node. -->
  <xacro:arg name="params_file" default="../config/base.yaml"/>
  <xacro:property name="params_doc" value="${xacro.load_yaml(xacro.arg('params_file'))}"/>
  <xacro:property name="params" value="${params_doc['/**' if '/**' in params_doc
                                                     else 'base_node']['ros__parameters']}"/>

  <xacro:arg name="prefix" default=""/>
  <xacro:arg name="wheel_radius" default="${params.get('wheel_radius', 0.05)}"/>
  <xacro:arg name="wheel_separation" default="${params.get('wheel_separation', 0.3)}"/>
  <xacro:arg name="mass" default="${params.get('mass', 10.0)}"/>
  <xacro:arg name="inertia" default="${params.get('inertia', 0.5)}"/>
  <xacro:arg name="base_frame_id" default="${params.get('base_frame_id', 'base_link')}"/>
  <xacro:arg name="footprint_frame_id" default="${params.get('footprint_frame_id', '')}"/>
  <xacro:arg name="left_wheel_joint"
             default="${params.get('left_wheel_joint', 'left_wheel_joint')}"/>
  <xacro:arg name="right_wheel_joint"
             default="${params.get('right_wheel_joint', 'right_wheel_joint')}"/>
  <xacro:arg name="scan_frame_id" default="${params.get('scan.frame_id', 'base_scan')}"/>
  <xacro:arg name="scan_mount" default="${' '.join(str(float(v)) for v in
                                                  params.get('scan.mount', [0.0, 0.0, 0.0]))}"/>
  <xacro:arg name="imu_frame_id" default="${params.get('imu.frame_id', 'imu_link')}"/>
  <xacro:arg name="imu_mount" default="${' '.join(str(float(v)) for v in
                                                 params.get('imu.mount', [0.0, 0.0, 0.0]))}"/>
  <xacro:arg name="wheel_width" default="0.04"/>
  <xacro:arg name="base_length" default="0.40"/>
  <xacro:arg name="base_width" default="0.24"/>
  <xacro:arg name="base_height" default="0.12"/>
  <xacro:arg name="caster_radius" default="0.025"/>

  <xacro:property name="prefix" value="$(arg prefix)"/>
  <xacro:property name="r" value="${float(xacro.arg('wheel_radius'))}"/>
  <xacro:property name="l" value="${float(xacro.arg('wheel_separation'))}"/>
  <xacro:property name="m" value="${float(xacro.arg('mass'))}"/>
  <xacro:property name="J" value="${float(xacro.arg('inertia'))}"/>
  <xacro:property name="wheel_width" value="$(arg wheel_width)"/>
  <xacro:property name="base_length" value="$(arg base_length)"/>
  <xacro:property name="base_width" value="$(arg base_width)"/>
  <xacro:property name="base_height" value="$(arg base_height)"/>
  <xacro:property name="caster_radius" value="$(arg caster_radius)"/>
  <!-- The chassis rests on the caster ball: its underside is one ball diameter up. -->
  <xacro:property name="chassis_z" value="${2 * caster_radius + base_height / 2}"/>

  <material name="chassis"><color rgba="0.20 0.45 0.75 1.0"/></material>
  <material name="wheel"><color rgba="0.10 0.10 0.10 1.0"/></material>
  <material name="caster"><color rgba="0.60 0.60 0.60 1.0"/></material>

  <link name="${prefix}$(arg base_frame_id)">
    <visual>
      <origin xyz="0 0 ${chassis_z}"/>
      <geometry><box size="${base_length} ${base_width} ${base_height}"/></geometry>
      <material name="chassis"/>
    </visual>
    <collision>
      <origin xyz="0 0 ${chassis_z}"/>
      <geometry><box size="${base_length} ${base_width} ${base_height}"/></geometry>
    </collision>
    <!-- The lumped model (eq. 2.3): all of m, and J about the vertical axis through the axle
         centre. Roll and pitch share J as a flat plate does (ixx + iyy = izz), plus the
         chassis height, so the inertia is physically valid. -->
    <inertial>
      <origin xyz="0 0 ${chassis_z}"/>
      <mass value="${m}"/>
      <inertia ixx="${J / 2 + m * base_height ** 2 / 12}" ixy="0" ixz="0"
               iyy="${J / 2 + m * base_height ** 2 / 12}" iyz="0" izz="${J}"/>
    </inertial>
  </link>

  <xacro:if value="${xacro.arg('footprint_frame_id') != ''}">
    <link name="${prefix}$(arg footprint_frame_id)"/>
    <joint name="footprint_joint" type="fixed">
      <parent link="${prefix}$(arg footprint_frame_id)"/>
      <child link="${prefix}$(arg base_frame_id)"/>
      <origin xyz="0 0 0"/>
    </joint>
  </xacro:if>

  <xacro:macro name="wheel" params="side name y">
    <link name="${prefix}${side}_wheel_link">
      <visual>
        <origin rpy="${pi / 2} 0 0"/>
        <geometry><cylinder radius="${r}" length="${wheel_width}"/></geometry>
        <material name="wheel"/>
      </visual>
      <collision>
        <origin rpy="${pi / 2} 0 0"/>
        <geometry><cylinder radius="${r}" length="${wheel_width}"/></geometry>
      </collision>
    </link>
    <joint name="${name}" type="continuous">
      <parent link="${prefix}$(arg base_frame_id)"/>
      <child link="${prefix}${side}_wheel_link"/>
      <origin xyz="0 ${y} ${r}"/>
      <axis xyz="0 1 0"/>
    </joint>
  </xacro:macro>

  <xacro:wheel side="left" name="$(arg left_wheel_joint)" y="${l / 2}"/>
  <xacro:wheel side="right" name="$(arg right_wheel_joint)" y="${-l / 2}"/>

  <link name="${prefix}caster_link">
    <visual>
      <geometry><sphere radius="${caster_radius}"/></geometry>
      <material name="caster"/>
    </visual>
    <collision>
      <geometry><sphere radius="${caster_radius}"/></geometry>
    </collision>
  </link>
  <joint name="caster_joint" type="fixed">
    <parent link="${prefix}$(arg base_frame_id)"/>
    <child link="${prefix}caster_link"/>
    <origin xyz="${-(base_length / 2 - caster_radius)} 0 ${caster_radius}"/>
  </joint>

  <xacro:property name="scan_mount" value="${[float(v) for v in
                                              xacro.arg('scan_mount').split()]}"/>
  <xacro:property name="laser_height" value="0.04"/>
  <link name="${prefix}$(arg scan_frame_id)">
    <visual>
      <origin xyz="0 0 ${2 * caster_radius + base_height + laser_height / 2}"/>
      <geometry><cylinder radius="0.035" length="${laser_height}"/></geometry>
      <material name="wheel"/>
    </visual>
  </link>
  <joint name="scan_joint" type="fixed">
    <parent link="${prefix}$(arg base_frame_id)"/>
    <child link="${prefix}$(arg scan_frame_id)"/>
    <origin xyz="${scan_mount[0]} ${scan_mount[1]} 0" rpy="0 0 ${scan_mount[2]}"/>
  </joint>

  <xacro:property name="imu_mount" value="${[float(v) for v in
                                             xacro.arg('imu_mount').split()]}"/>
  <link name="${prefix}$(arg imu_frame_id)">
    <visual>
      <origin xyz="0 0 ${2 * caster_radius + base_height + 0.005}"/>
      <geometry><box size="0.03 0.03 0.01"/></geometry>
      <material name="caster"/>
    </visual>
  </link>
  <joint name="imu_joint" type="fixed">
    <parent link="${prefix}$(arg base_frame_id)"/>
    <child link="${prefix}$(arg imu_frame_id)"/>
    <origin xyz="${imu_mount[0]} ${imu_mount[1]} 0" rpy="0 0 ${imu_mount[2]}"/>
  </joint>
</robot>
