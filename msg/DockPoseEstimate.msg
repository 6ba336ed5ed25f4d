# One Neural Dock Pose Estimator (NDPE) estimate, made from one camera image.
#
# header.stamp    : the stamp of the image the estimate was made from (not the
#                   time of publication), so the pose can be matched to odometry.
# header.frame_id : the world frame W (the T265 odometry frame,
#                   camera_odom_frame by default) that `world` is expressed in.
Header header

# Frame the relative pose is expressed in: the boat's body frame B (base_link).
string base_frame

# Estimated dock pose relative to the boat, dT^ = B_T_D reduced to SE(2):
#   x   [m]   forward distance from base_link to the dock frame origin
#   y   [m]   leftward distance (REP-103: y left)
#   theta [rad] yaw of the dock frame in base_link, in (-pi, pi]
geometry_msgs/Pose2D relative

# The same dock pose in the world frame: W_T_D^ = W_T_B(header.stamp) * dT^.
#   x, y [m], theta [rad], in header.frame_id
geometry_msgs/Pose2D world

# Covariance of `relative`, row-major 3x3 over (x, y, theta):
#   units m^2 (x,y block), m*rad (cross terms), rad^2 (theta,theta).
# All zeros means "unknown"; a consumer must not treat zeros as certainty.
float64[9] covariance

# Seconds from header.stamp (image capture) to the moment this was published.
float64 latency

# Identifier of the model that made the estimate (checkpoint name and hash),
# or the name of the non-neural source (e.g. "remembered_dock", "oracle").
string model_id
