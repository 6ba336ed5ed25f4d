<!-- The MANUAL step test that `rosrun usv_docking identify BAG` fits: the controller in MANUAL,
     step_test_node's cmd_vel steps (surge ahead and astern, then yaw both ways, each held
     hold:= s and coasted coast:= s; about 3 minutes), recorded to bag:=. The launch ends by
     itself when the test is done, and the controller is left in STOP.

     On the boat (calm water, about 40 m clear ahead, someone on the estop):
       roslaunch usv_docking step_test.launch [port:=/dev/ttyUSB0] [bag:=~/step_test.bag]
     In the simulator (no camera, no wind):
       roslaunch usv_docking step_test.launch source:=sim [realtime_factor:=4] [seed:=0]
     Then: rosrun usv_docking identify ~/step_test.bag   (docs/commissioning.md, "Identification")
     A second run with controller_config:=THE_IDENTIFIED.yaml checks the fit: the MANUAL speeds
     then match cmd_vel.

     Recorded: /camera/odom/sample (the T265's odometry: body twist), /controller/command (the PWM
     sent, the mode), /cmd_vel (the steps), /stm32_sim/applied (the simulator only: the PWM the
     MCU applied). identify needs the first two. -->
<launch>
  <arg name="source" default="t265"/>  <!-- t265 | sim -->
  <arg name="bag" default="$(env HOME)/step_test.bag"/>
  <arg name="port" default="$(eval '/tmp/usv_docking_sim/stm32' if arg('source') == 'sim' else '/dev/ttyUSB0')"/>
  <!-- An overlay on config/controller.yaml (identify's output), loaded after it; empty: none. -->
  <arg name="controller_config" default=""/>
  <arg name="hold" default="8.0"/>
  <arg name="coast" default="6.0"/>
  <!-- The steps as a YAML list of [v m/s, omega rad/s]; empty: the full test (control/identify.py DEFAULT_STEPS). -->
  <arg name="steps" default=""/>
  <!-- source:=sim only. start: the dock as seen from base_link; far behind, out of the way. -->
  <arg name="seed" default="0"/>
  <arg name="start" default="[-60.0, 0.0, 0.0]"/>
  <arg name="realtime_factor" default="1.0"/>
  <arg name="wind_speed" default="0.0"/>

  <param name="/use_sim_time" value="$(eval source == 'sim')"/>

  <include if="$(eval source == 't265')" file="$(find realsense2_camera)/launch/rs_t265.launch"/>
  <include if="$(eval source == 'sim')" file="$(find usv_docking)/launch/sim.launch">
    <arg name="controller" value="false"/>
    <arg name="camera" value="false"/>
    <arg name="port" value="$(arg port)"/>
    <arg name="seed" value="$(arg seed)"/>
    <arg name="start" value="$(arg start)"/>
    <arg name="realtime_factor" value="$(arg realtime_factor)"/>
    <arg name="wind_speed" value="$(arg wind_speed)"/>
  </include>

  <node pkg="usv_docking" type="controller_node" name="controller" output="screen">
    <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
    <rosparam command="load" file="$(find usv_docking)/config/controller.yaml"/>
    <rosparam if="$(eval controller_config != '')" command="load" file="$(arg controller_config)"/>
    <param name="port" value="$(arg port)"/>
    <param name="initial_mode" value="STOP"/>
    <!-- The steps must reach the mixer unclipped; the last yaw step asks for more than the hull gives. -->
    <param name="manual_max_speed" value="1.0"/>
    <param name="manual_max_yaw_rate" value="3.0"/>
    <remap from="odom" to="/camera/odom/sample"/>
  </node>

  <node pkg="usv_docking" type="step_test_node" name="step_test" output="screen">
    <param name="hold" value="$(arg hold)"/>
    <param name="coast" value="$(arg coast)"/>
    <rosparam if="$(eval steps != '')" param="steps" subst_value="true">$(arg steps)</rosparam>
    <remap from="odom" to="/camera/odom/sample"/>
  </node>

  <node pkg="rosbag" type="record" name="step_test_record" output="screen"
        args="-O $(arg bag) /camera/odom/sample /controller/command /cmd_vel /stm32_sim/applied"/>
</launch>
