# The simulated hull touched the dock (ground truth; the stack never uses it).
#
# header.stamp    : simulated time of the contact.
# header.frame_id : the simulator's ground-truth world frame (sim_world).
Header header

# Approach speed of the hull point along the contact normal just before the
# contact [m/s], >= 0. The docking trials count contacts faster than 0.5 m/s.
float64 impact_speed

# Contact point in header.frame_id [m] (z = 0, the water line).
geometry_msgs/Point point

# Unit normal in header.frame_id pointing from the dock into the hull.
geometry_msgs/Vector3 normal

# Index of the nearest of the 16 dock blocks, and the penetration the
# simulator undid so the hull cannot pass through [m].
int32 block
float64 depth
