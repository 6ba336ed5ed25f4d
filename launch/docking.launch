<!-- Autonomous docking on the boat's NUC: T265 in, NDPE estimates, PBVS goals over tf2,
     cascaded PID + mixer out to the STM32 over UART.

     roslaunch usv_docking docking.launch [port:=/dev/ttyUSB0] [model:=PATH] [t265:=true]
                                          [autostart:=false] [ns:=/]
     Start docking:  rosservice call /pbvs/start      abort: rosservice call /pbvs/abort
     Stop at once:   rostopic pub -1 /estop std_msgs/Bool true
     The controller starts in AUTO but holds neutral until pbvs_node broadcasts a
     dock_goal (after /pbvs/start), and whenever the goal, the odometry or the link go stale. -->
<launch>
  <arg name="ns" default="/"/>
  <arg name="t265" default="true"/>
  <arg name="port" default="/dev/ttyUSB0"/>
  <arg name="model" default="$(find usv_docking)/models/ndpe.pt"/>
  <arg name="autostart" default="false"/>
  <arg name="rviz" default="false"/>
  <!-- camera_pose_frame -> base_link: base_link 0.45 m behind and 0.25 m below the T265
       (config/frames.yaml base_in_pose_frame; the simulator's mount). -->
  <arg name="mount" default="-0.45 0 -0.25 0 0 0"/>

  <!-- realsense-ros 2.3.x; the fisheye stream is off unless asked for. -->
  <include if="$(arg t265)" file="$(find realsense2_camera)/launch/rs_t265.launch">
    <arg name="enable_fisheye1" value="true"/>
  </include>

  <group ns="$(arg ns)">
    <node pkg="tf2_ros" type="static_transform_publisher" name="base_link_mount"
          args="$(arg mount) camera_pose_frame base_link"/>

    <node pkg="usv_docking" type="ndpe_node" name="ndpe" output="screen" required="true">
      <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
      <param name="model" value="$(arg model)"/>
      <remap from="image" to="/camera/fisheye1/image_raw"/>
      <remap from="camera_info" to="/camera/fisheye1/camera_info"/>
    </node>

    <node pkg="usv_docking" type="pbvs_node" name="pbvs" output="screen">
      <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
      <rosparam command="load" file="$(find usv_docking)/config/pbvs.yaml"/>
      <param name="node/autostart" value="$(arg autostart)"/>
      <remap from="estimate" to="ndpe/estimate"/>
    </node>

    <node pkg="usv_docking" type="controller_node" name="controller" output="screen">
      <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
      <rosparam command="load" file="$(find usv_docking)/config/controller.yaml"/>
      <param name="port" value="$(arg port)"/>
      <param name="initial_mode" value="AUTO"/>
      <remap from="odom" to="/camera/odom/sample"/>
    </node>
    <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz" args="-d $(find usv_docking)/config/docking.rviz"/>
  </group>
</launch>
