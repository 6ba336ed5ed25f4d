<!-- Auto-labeling data collection (the paper's procedure): start with the boat docked,
     drive it around the pre-docking area by hand, every image-odometry pair is labeled
     with the dock pose seen from base_link and written under output_dir.

     On the boat (T265 started with enable_fisheye1:=true):
       roslaunch usv_docking collect.launch [output_dir:=~/usv_docking/data] [dock_source:=first_odometry]
                                            [resume:=false] [autostart:=true] [controller:=false] [port:=/dev/ttyUSB0]
     Teleop is yours: anything publishing geometry_msgs/Twist on /cmd_vel, e.g.
       rosrun teleop_twist_keyboard teleop_twist_keyboard.py     (or a joystick with teleop_twist_joy)
     which controller_node drives in MANUAL mode. controller_node needs the STM32's serial
     port, so it is only started with controller:=true (it then starts in MANUAL);
     without it, run your own thruster driver.
     From a laptop on the same master:
       rosservice call /data_logger/mark_dock   "the boat is docked now": new scene
       rosservice call /data_logger/stop        close the scene; /data_logger/start continues it
     After a crash (kill -9, power): relaunch with resume:=true to repair and continue the newest scene.

     In the simulator: sim:=true includes sim.launch (simulated T265 topics on /clock and
     its own controller_node on the simulated STM32's pseudo-terminal; drive it by hand as
     sim.launch says) with the explorer driving: roslaunch usv_docking collect.launch sim:=true seed:=3
     output_dir:=/tmp/sim_data. With pairs:=N it goes on scene after scene (collect_cycler_node:
     pairs_per_scene:=400 rows, then the simulator's next seeded scene, a new dock mark) and the
     launch ends after N pairs: roslaunch usv_docking collect.launch sim:=true pairs:=2000. -->
<launch>
  <arg name="output_dir" default="~/usv_docking/data"/>
  <arg name="dock_source" default="first_odometry"/>  <!-- first_odometry | param | service -->
  <arg name="resume" default="false"/>
  <arg name="autostart" default="true"/>
  <arg name="image_topic" default="/camera/fisheye1/image_raw"/>
  <arg name="odom_topic" default="/camera/odom/sample"/>
  <arg name="controller" default="false"/>  <!-- boat only: controller_node on the STM32 serial port -->
  <arg name="port" default="/dev/ttyUSB0"/>
  <arg name="sim" default="false"/>
  <arg name="seed" default="0"/>  <!-- sim:=true only: the (first) scene -->
  <arg name="pairs" default="0"/>  <!-- sim:=true only: > 0: scene after scene until this many pairs, then exit -->
  <arg name="pairs_per_scene" default="400"/>  <!-- sim:=true, pairs:=N only -->

  <node pkg="usv_docking" type="data_logger_node" name="data_logger" output="screen">
    <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
    <rosparam command="load" file="$(find usv_docking)/config/data_logger.yaml"/>
    <param name="output_dir" value="$(arg output_dir)"/>
    <param name="dock_source" value="$(arg dock_source)"/>
    <param name="resume" value="$(arg resume)"/>
    <param name="autostart" value="$(arg autostart)"/>
    <remap from="image" to="$(arg image_topic)"/>
    <remap from="odom" to="$(arg odom_topic)"/>
  </node>

  <group unless="$(arg sim)">
    <node if="$(arg controller)" pkg="usv_docking" type="controller_node" name="controller" output="screen">
      <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
      <rosparam command="load" file="$(find usv_docking)/config/controller.yaml"/>
      <param name="port" value="$(arg port)"/>
      <param name="initial_mode" value="MANUAL"/>  <!-- teleop: cmd_vel drives the thrusters -->
      <remap from="odom" to="$(arg odom_topic)"/>
    </node>
  </group>

  <!-- Simulator: the water world, simulated T265 and STM32, its controller in MANUAL, and
       the explorer driving it. The boat starts docked (the paper's procedure), so the
       first odometry marks the dock; the explorer backs it out and wanders. One scene per
       launch (seed:=N places another dock) unless pairs:=N, which cycles scenes until N pairs
       (the offline equivalent, without ROS: rosrun usv_docking sim_dataset). -->
  <group if="$(arg sim)">
    <include file="$(find usv_docking)/launch/sim.launch">
      <arg name="seed" value="$(arg seed)"/>
      <arg name="start" value="[0.0, 0.0, 0.0]"/>
    </include>
    <node pkg="usv_docking" type="explorer_node" name="explorer" output="screen">
      <param name="seed" value="$(arg seed)"/>
    </node>
    <node pkg="rosservice" type="rosservice" name="manual_mode" args="call --wait /controller/set_mode MANUAL"/>
    <node if="$(eval int(pairs) > 0)" pkg="usv_docking" type="collect_cycler_node" name="collect_cycler"
          output="screen" required="true">
      <param name="pairs" value="$(arg pairs)"/>
      <param name="pairs_per_scene" value="$(arg pairs_per_scene)"/>
      <param name="output_dir" value="$(arg output_dir)"/>
    </node>
  </group>
</launch>
