# What the controller asks the two rear thrusters to do, published every
# control cycle (for rqt_plot, rosbag and the simulated boat).
#
# header.stamp    : time the command was computed.
# header.frame_id : base_link.
Header header

# Controller modes.
uint8 MODE_STOP=0      # neutral PWM on both thrusters, always safe
uint8 MODE_MANUAL=1    # efforts from cmd_vel (teleop / joystick)
uint8 MODE_AUTO=2      # efforts from the cascaded PID following dock_goal
uint8 mode

# PWM pulse widths sent to the ESCs [microseconds], already clipped to the
# configured [pwm_min, pwm_max]; neutral (typically 1500 us) means no thrust.
float64 left_pwm
float64 right_pwm

# Normalised efforts the PWM came from [-1 .. 1]: -1 full reverse,
# 0 neutral, +1 full forward.
float64 left_effort
float64 right_effort

# Why the command is what it is when it is not plain tracking, e.g.
# "estop", "stale odometry", "goal stale 0.8 s"; empty when nominal.
string reason
