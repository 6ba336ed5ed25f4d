<!-- The stack against the simulated water world, on simulated time:
     sim_node (T265 topics, /clock), the simulated STM32 on a pseudo-terminal,
     and controller_node driving it over that pty, exactly as on the boat.

     roslaunch usv_docking sim.launch [seed:=0] [camera:=true] [realtime_factor:=1.0]
                                      [start:="[6.0, 0.0, 0.0]"] [controller:=true] [dock:=false estimator:=oracle|open_loop|ndpe model:=PATH autostart:=true] [rviz:=false] [wind_speed:=-1]
                                      [current_speed:=-1 current_direction:=0] [variation:="{mass_scale: 1.2}"]
                                      [camera_rate:=-1] [camera_replay:=0]
                                      [ns:=/] [frame_prefix:=] [clock:=true] [port:=/tmp/usv_docking_sim/stm32]

     Drive it by hand: rosservice call /controller/set_mode MANUAL, then publish
     geometry_msgs/Twist on /cmd_vel (teleop_twist_keyboard, a joystick, or
     rostopic pub -r 10 /cmd_vel geometry_msgs/Twist '{linear: {x: 0.3}}').
     For several boats on one master give each its own ns, frame_prefix and port, and all but
     one clock:=false (one /clock; the others follow it), e.g. test/rostest/two_boats.test. -->
<launch>
  <arg name="ns" default="/"/>
  <arg name="frame_prefix" default=""/>
  <!-- false for every boat but one on a shared master: its simulator follows the other's /clock. -->
  <arg name="clock" default="true"/>
  <arg name="seed" default="0"/>
  <arg name="camera" default="true"/>
  <arg name="realtime_factor" default="1.0"/>
  <!-- The dock as seen from base_link at start [x m, y m, yaw rad]: 6 m ahead, on its axis. -->
  <arg name="start" default="[6.0, 0.0, 0.0]"/>
  <arg name="port" default="/tmp/usv_docking_sim/stm32"/>
  <!-- Mean wind [m/s]; negative keeps config/sim_world.yaml's (3.36 m/s, the paper's trials). -->
  <arg name="wind_speed" default="-1"/>
  <!-- Current [m/s] flowing toward current_direction [rad in sim_world]; negative speed keeps the world file's. -->
  <arg name="current_speed" default="-1"/>
  <arg name="current_direction" default="0"/>
  <!-- The boat varied (a YAML flow mapping of usv_docking.sim.variation.PlantVariation fields, e.g.
       "{mass_scale: 1.2, thrust_expo: 0.6, reverse_ratio: 0.6, yaw_damping_scale: 0.8, thruster_time_constant: 0.2}");
       {} is the shipped boat. The simulator writes what it runs as /sim/conditions. -->
  <arg name="variation" default="{}"/>
  <!-- Camera frame rate [Hz]; negative keeps config/sim_boat.yaml's (30). -->
  <arg name="camera_rate" default="-1"/>
  <!-- N > 0: render N frames, then loop them instead of rendering (bench-ndpe: the node's own rate). -->
  <arg name="camera_replay" default="0"/>
  <arg name="controller" default="true"/>
  <arg name="rviz" default="false"/>
  <!-- The docking loop: an estimator + pbvs_node, the controller in AUTO, docking starts at once. -->
  <arg name="dock" default="false"/>
  <!-- With dock:=true: pbvs_node starts docking at once; false: it waits for /pbvs/start or a Dock goal. -->
  <arg name="autostart" default="true"/>
  <!-- Where dock estimates come from: ndpe (the model on the fisheye), oracle (ground truth +
       noise) or open_loop (the dock remembered in drifting VIO); the last two: simulator only. -->
  <arg name="estimator" default="oracle"/>
  <arg name="model" default="$(find usv_docking)/models/ndpe.pt"/>
  <!-- ndpe_node's torch threads (0: torch's default; 1 measured best beside the simulator, docs/ndpe.md)
       and its tracked look (true: look around the last answer). -->
  <arg name="ndpe_threads" default="1"/>
  <arg name="ndpe_track" default="true"/>
  <!-- open_loop estimator: metres travelled since the dock was marked (sets the VIO drift it carries). -->
  <arg name="excursion" default="60.0"/>

  <param name="/use_sim_time" value="true"/>

  <group ns="$(arg ns)">
    <node pkg="usv_docking" type="sim_node" name="sim" output="screen" required="true">
      <param name="boat_config" value="$(find usv_docking)/config/sim_boat.yaml"/>
      <param name="world_config" value="$(find usv_docking)/config/sim_world.yaml"/>
      <param name="seed" value="$(arg seed)"/>
      <param name="camera" value="$(arg camera)"/>
      <param name="realtime_factor" value="$(arg realtime_factor)"/>
      <param name="frame_prefix" value="$(arg frame_prefix)"/>
      <param name="publish_clock" value="$(arg clock)"/>
      <param name="wind_speed" value="$(arg wind_speed)"/>
      <param name="current_speed" value="$(arg current_speed)"/>
      <param name="current_direction" value="$(arg current_direction)"/>
      <rosparam param="plant_variation" subst_value="true">$(arg variation)</rosparam>
      <param name="camera_rate" value="$(arg camera_rate)"/>
      <param name="camera_replay" value="$(arg camera_replay)"/>
      <rosparam param="start_dock_relative" subst_value="true">$(arg start)</rosparam>
      <remap from="thrust" to="stm32_sim/applied"/>
    </node>

    <node pkg="usv_docking" type="stm32_sim_node" name="stm32_sim" output="screen">
      <param name="link_path" value="$(arg port)"/>
    </node>

    <node if="$(arg controller)" pkg="usv_docking" type="controller_node" name="controller" output="screen">
      <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
      <rosparam command="load" file="$(find usv_docking)/config/controller.yaml"/>
      <param name="base_frame" value="$(arg frame_prefix)base_link"/>
      <param name="goal_frame" value="$(arg frame_prefix)dock_goal"/>
      <param name="port" value="$(arg port)"/>
      <param name="initial_mode" value="$(eval 'AUTO' if arg('dock') else 'STOP')"/>
      <remap from="odom" to="camera/odom/sample"/>
    </node>

    <group if="$(arg dock)">
      <node if="$(eval estimator in ('oracle', 'open_loop'))" pkg="usv_docking" type="oracle_estimator_node"
            name="estimator" output="screen">
        <param name="mode" value="$(arg estimator)"/>
        <param name="excursion" value="$(arg excursion)"/>
        <param name="boat_config" value="$(find usv_docking)/config/sim_boat.yaml"/>
        <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
        <param name="seed" value="$(arg seed)"/>
        <param name="world_frame" value="$(arg frame_prefix)camera_odom_frame"/>
        <param name="base_frame" value="$(arg frame_prefix)base_link"/>
      </node>
      <node if="$(eval estimator == 'ndpe')" pkg="usv_docking" type="ndpe_node" name="estimator" output="screen">
        <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
        <param name="model" value="$(arg model)"/>
        <param name="threads" value="$(arg ndpe_threads)"/>
        <param name="track" value="$(arg ndpe_track)"/>
        <param name="world_frame" value="$(arg frame_prefix)camera_odom_frame"/>
        <param name="base_frame" value="$(arg frame_prefix)base_link"/>
        <remap from="image" to="camera/fisheye1/image_raw"/>
        <remap from="camera_info" to="camera/fisheye1/camera_info"/>
      </node>
      <node pkg="usv_docking" type="pbvs_node" name="pbvs" output="screen">
        <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
        <rosparam command="load" file="$(find usv_docking)/config/pbvs.yaml"/>
        <param name="world_frame" value="$(arg frame_prefix)camera_odom_frame"/>
        <param name="base_frame" value="$(arg frame_prefix)base_link"/>
        <param name="node/goal_frame" value="$(arg frame_prefix)dock_goal"/>
        <param name="node/dock_frame" value="$(arg frame_prefix)dock"/>
        <param name="node/autostart" value="$(arg autostart)"/>
        <remap from="estimate" to="estimator/estimate"/>
      </node>
    </group>

    <!-- docking.rviz shows the boat's /ndpe/overlay; here the estimator node is named estimator. -->
    <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz" args="-d $(find usv_docking)/config/docking.rviz">
      <remap from="/ndpe/overlay" to="estimator/overlay"/>
    </node>
  </group>
</launch>
