# Frames shared by every node (REP-105 names, REP-103 axes and units).
# World frame W: the T265 odometry frame.
world_frame: camera_odom_frame
# The boat's body frame B.
base_frame: base_link
# base_link in camera_pose_frame, [x m, y m, yaw rad]: the T265 sits on the bow,
# about 0.45 m ahead of the hull centre (USV 1100 x 780 mm, paper Table
# "Hardware specifications"), so base_link is 0.45 m behind the camera pose.
base_in_pose_frame: [-0.45, 0.0, 0.0]
