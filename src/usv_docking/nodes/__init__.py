"""ROS glue for the executables in scripts/ (these modules may import rospy)."""
