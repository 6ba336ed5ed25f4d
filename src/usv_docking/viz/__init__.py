"""What the operator sees: rviz markers, the camera overlay, the docking report.

Pure functions (numpy, cv2, matplotlib, message classes; no rospy): the nodes
only decide when to call them (while someone subscribes) and publish the result.

* :mod:`usv_docking.viz.markers`: pbvs_node's ``~markers`` (visualization_msgs/MarkerArray).
* :mod:`usv_docking.viz.overlay`: ndpe_node's ``~overlay`` (the fisheye frame with the dock drawn on it).
* :mod:`usv_docking.viz.report`: ``docking_report BAG`` (one PNG per run).
"""
