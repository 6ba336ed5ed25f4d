# remembered_dock_node (open-loop baseline). Load frames.yaml first.
# Where W_T_D comes from: first_odometry (boat starts docked), param, service.
dock_source: first_odometry
# [x m, y m, yaw rad] of the dock in world_frame; used when dock_source is param.
dock_pose: [0.0, 0.0, 0.0]
# Estimates per second [Hz]; 0 publishes one per odometry message (200 Hz).
rate: 10.0
