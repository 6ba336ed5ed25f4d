# The docking supervisor's (pbvs_node's) view of the world, published at its
# loop rate.
#
# header.stamp    : time of publication.
# header.frame_id : the world frame W that `dock` and `goal` are expressed in.
Header header

# Phases, in the order a docking normally runs through them.
uint8 PHASE_IDLE=0      # not docking; nothing is commanded
uint8 PHASE_SEARCH=1    # waiting for consistent dock estimates
uint8 PHASE_APPROACH=2  # driving to the pre-dock point on the dock's axis
uint8 PHASE_ALIGN=3     # turning onto the dock's axis at the pre-dock point
uint8 PHASE_FINAL=4     # straight in along the dock's axis
uint8 PHASE_DOCKED=5    # inside the docking area; thrust neutral
uint8 PHASE_ABORTED=6   # stopped; `reason` says why
uint8 phase

# The supervisor's state (docs/pbvs.md, "DockingSupervisor"): the phase's name, or within
# FINAL one of TRACK (in along the axis), HOLD (estimates rejected: holding still), PUSH
# (stalled near the goal: more thrust) and BACK_OUT (astern to the commit line).
string state

# Filtered dock pose W_T_D in the world frame (x, y [m], theta [rad]).
geometry_msgs/Pose2D dock

# The goal currently handed to the controller (world frame, m / rad).
geometry_msgs/Pose2D goal

# Euclidean distance from base_link to the goal [m] and the heading error
# (goal yaw minus boat yaw, wrapped to (-pi, pi]) [rad].
float64 distance_error
float64 heading_error

# Dock estimates accepted into / rejected from the filter since start.
uint32 accepted_estimates
uint32 rejected_estimates

# How often the supervisor, since start, backed out (-> BACK_OUT), held still (-> HOLD),
# pushed (-> PUSH), went back to APPROACH from FINAL, and (re)searched for the dock (the
# first search included).
uint32 back_outs
uint32 holds
uint32 pushes
uint32 reapproaches
uint32 searches

# Human-readable explanation of the current phase or last transition.
string reason
