<!-- Autonomous docking on the boat's NUC: T265 in, NDPE estimates, PBVS goals over tf2,
     cascaded PID + mixer out to the STM32 over UART.

     roslaunch usv_docking docking.launch [port:=/dev/ttyUSB0] [model:=PATH] [source:=t265]
                                          [autostart:=false] [ns:=/] [rviz:=false] [mount:="x y z yaw pitch roll"]
     Start docking:  rosservice call /pbvs/start      abort: rosservice call /pbvs/abort
     Stop at once:   rostopic pub -1 /estop std_msgs/Bool true
     The controller starts in AUTO but holds neutral until pbvs_node broadcasts a
     dock_goal (after /pbvs/start), and whenever the goal, the odometry or the link go stale.

     Where the camera and odometry come from (source:=):
       t265    the RealSense T265 through realsense2_camera (the boat; the default)
       topics  nothing is started: /camera/fisheye1/*, /camera/odom/sample and their tf come from
               elsewhere (t265:=false means this); add sim_time:=true when they run on /clock
       bag     rosbag play (on its clock) bag:=PATH (a recorded T265 run: sim_record, rosbag record)
       sim     the simulator (sim.launch without its controller): sim_node's T265 topics on /clock
               and the simulated STM32 on a pty, which this launch's controller opens as its port
               (port:= defaults to that pty); seed:=, start:=, realtime_factor:=
     estimator:=ndpe (default: ndpe_node on the fisheye, model:=) or, with source:=sim only,
     oracle (the simulator's ground truth + noise, no images rendered).
     record:=true writes the run's bag (record_prefix:=, default ~/.ros/docking_<date>.bag) with the
     topics docking_report reads:  rosrun usv_docking docking_report BAG -->
<launch>
  <arg name="ns" default="/"/>
  <arg name="t265" default="true"/>
  <arg name="source" default="$(eval 't265' if arg('t265') else 'topics')"/>  <!-- t265 | topics | bag | sim -->
  <arg name="sim_time" default="$(eval arg('source') in ('bag', 'sim'))"/>
  <arg name="bag" default=""/>  <!-- source:=bag: the recorded run -->
  <arg name="port" default="$(eval '/tmp/usv_docking_sim/stm32' if arg('source') == 'sim' else '/dev/ttyUSB0')"/>
  <arg name="model" default="$(find usv_docking)/models/ndpe.pt"/>
  <arg name="estimator" default="ndpe"/>  <!-- ndpe | oracle (source:=sim only) -->
  <arg name="ndpe_threads" default="1"/>  <!-- ndpe_node's torch threads (0: torch's default) -->
  <arg name="autostart" default="false"/>
  <arg name="rviz" default="false"/>
  <arg name="record" default="false"/>
  <arg name="record_prefix" default="docking"/>  <!-- relative: under ROS_HOME (~/.ros) -->
  <!-- camera_pose_frame -> base_link: base_link 0.45 m behind and 0.25 m below the T265
       (config/frames.yaml base_in_pose_frame; the simulator's mount). Measure your boat's:
       docs/commissioning.md, "Mount". -->
  <arg name="mount" default="-0.45 0 -0.25 0 0 0"/>
  <!-- source:=sim only -->
  <arg name="seed" default="0"/>
  <arg name="start" default="[6.0, 0.0, 0.0]"/>
  <arg name="realtime_factor" default="1.0"/>
  <arg name="camera" default="$(eval arg('estimator') == 'ndpe')"/>

  <param name="/use_sim_time" value="$(arg sim_time)"/>

  <!-- realsense-ros 2.3.x; the fisheye stream is off unless asked for. -->
  <include if="$(eval source == 't265')" file="$(find realsense2_camera)/launch/rs_t265.launch">
    <arg name="enable_fisheye1" value="true"/>
  </include>
  <node if="$(eval source == 'bag')" pkg="rosbag" type="play" name="bag_source" required="true"
        args="--clock $(arg bag)"/>
  <include if="$(eval source == 'sim')" file="$(find usv_docking)/launch/sim.launch">
    <arg name="ns" value="$(arg ns)"/>
    <arg name="controller" value="false"/>
    <arg name="port" value="$(arg port)"/>
    <arg name="seed" value="$(arg seed)"/>
    <arg name="start" value="$(arg start)"/>
    <arg name="realtime_factor" value="$(arg realtime_factor)"/>
    <arg name="camera" value="$(arg camera)"/>
  </include>

  <group ns="$(arg ns)">
    <node pkg="tf2_ros" type="static_transform_publisher" name="base_link_mount"
          args="$(arg mount) camera_pose_frame base_link"/>

    <node if="$(eval estimator == 'ndpe')" pkg="usv_docking" type="ndpe_node" name="ndpe" output="screen"
          required="true">
      <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
      <param name="model" value="$(arg model)"/>
      <param name="threads" value="$(arg ndpe_threads)"/>
      <remap from="image" to="/camera/fisheye1/image_raw"/>
      <remap from="camera_info" to="/camera/fisheye1/camera_info"/>
    </node>
    <node if="$(eval estimator == 'oracle')" pkg="usv_docking" type="oracle_estimator_node" name="estimator"
          output="screen">
      <param name="boat_config" value="$(find usv_docking)/config/sim_boat.yaml"/>
      <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
      <param name="seed" value="$(arg seed)"/>
    </node>

    <node pkg="usv_docking" type="pbvs_node" name="pbvs" output="screen">
      <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
      <rosparam command="load" file="$(find usv_docking)/config/pbvs.yaml"/>
      <param name="node/autostart" value="$(arg autostart)"/>
      <remap from="estimate" to="$(eval 'ndpe/estimate' if estimator == 'ndpe' else 'estimator/estimate')"/>
    </node>

    <node pkg="usv_docking" type="controller_node" name="controller" output="screen">
      <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
      <rosparam command="load" file="$(find usv_docking)/config/controller.yaml"/>
      <param name="port" value="$(arg port)"/>
      <param name="initial_mode" value="AUTO"/>
      <remap from="odom" to="/camera/odom/sample"/>
    </node>
    <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz" args="-d $(find usv_docking)/config/docking.rviz"/>
    <!-- The topics of usv_docking.viz.report.REPORT_TOPICS that exist on the boat (plus the simulator's with source:=sim). -->
    <node if="$(arg record)" pkg="rosbag" type="record" name="record" output="screen"
          args="-o $(arg record_prefix) /pbvs/state /ndpe/estimate /estimator/estimate /camera/odom/sample
                /controller/command /tf_static /sim/ground_truth/odom /sim/ground_truth/dock /sim/contact"/>
  </group>
</launch>
