<!-- Open-loop baseline: dock estimates from odometry and a remembered dock pose.
     roslaunch usv_docking remembered_dock.launch [dock_source:=service] -->
<launch>
  <arg name="dock_source" default="first_odometry"/>
  <arg name="odom_topic" default="/camera/odom/sample"/>
  <node pkg="usv_docking" type="remembered_dock_node" name="remembered_dock" output="screen">
    <rosparam command="load" file="$(find usv_docking)/config/frames.yaml"/>
    <rosparam command="load" file="$(find usv_docking)/config/remembered_dock.yaml"/>
    <param name="dock_source" value="$(arg dock_source)"/>
    <remap from="odom" to="$(arg odom_topic)"/>
  </node>
</launch>
