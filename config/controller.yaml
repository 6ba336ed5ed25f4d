# controller_node private parameters (~name). Every key, its range and unit is
# also in usv_docking.control.cascade (CONTROLLER_PARAMS, NODE_PARAMS); a unit
# test keeps the two identical. Units in [brackets]; "live" = changeable at run
# time through dynamic_reconfigure, otherwise read once at start-up.
#
# The paper's cascade: outer PID pose error -> desired velocity, inner PID
# velocity error -> velocity demand, mixer (alpha, beta) -> efforts -> PWM, CLIP.

# --- node, read at start-up -------------------------------------------------
rate_hz: 50.0                # [Hz] control loop rate (1 .. 500)
goal_frame: "dock_goal"      # [-] tf2 frame followed in AUTO, looked up in base_link (frames.yaml base_frame)
tf_timeout: 0.01             # [s] tf2 lookup timeout for the goal; a miss keeps the last goal, which ages towards goal_timeout (0 .. 0.5)
initial_mode: "STOP"         # [-] mode at start-up: STOP, MANUAL or AUTO; STOP so nothing moves until asked

# --- serial link to the STM32, read at start-up ----------------------------------
port: "/dev/ttyUSB0"         # [-] serial device; in sim.launch the stm32_sim's pty symlink
baud: 115200                 # [baud] UART speed (1200 .. 4000000); a pty ignores it
write_timeout: 0.02          # [s] pyserial write timeout; a timeout is a link fault -> reconnect (0.001 .. 1)
reconnect_interval: 0.5      # [s] wait between attempts to reopen a vanished port (0.01 .. 10)
interbyte_timeout: 0.05      # [s] a partial frame whose next byte is later than this is dropped (0.001 .. 1)
telemetry_timeout: 0.2       # [s] no fresh STM32 telemetry for this long -> link lost -> neutral (0.01 .. 5)

# --- outer loop: distance -> surge speed (live) -----------------------------------
surge_pos_kp: 0.4            # [(m/s)/m] proportional gain (0 .. 5)
surge_pos_ki: 0.0            # [(m/s)/(m s)] integral gain (0 .. 2); 0: the goal moves every NDPE frame
surge_pos_kd: 0.0            # [(m/s) s/m] derivative gain on the approach speed (0 .. 5)

# --- outer loop: heading error -> yaw rate (live) ---------------------------------
yaw_kp: 1.0                  # [(rad/s)/rad] proportional gain (0 .. 10)
yaw_ki: 0.0                  # [(rad/s)/(rad s)] integral gain (0 .. 5)
yaw_kd: 0.1                  # [(rad/s) s/rad] derivative gain on the measured yaw rate (0 .. 5)

# --- inner loop: surge speed error -> surge demand (live) -------------------------
surge_vel_kp: 0.5            # [(m/s)/(m/s)] proportional gain (0 .. 10)
surge_vel_ki: 0.2            # [(m/s)/(m/s s)] integral gain (0 .. 10): drag the alpha model misses
surge_vel_kd: 0.0            # [(m/s) s/(m/s)] derivative gain on the measured surge speed (0 .. 2)
surge_vel_correction_max: 0.3  # [m/s] the inner surge PID's output is bounded to +- this (0 .. 2)

# --- inner loop: yaw rate error -> yaw demand (live) ------------------------------
yaw_rate_kp: 0.5             # [(rad/s)/(rad/s)] proportional gain (0 .. 10)
yaw_rate_ki: 0.2             # [(rad/s)/(rad/s s)] integral gain (0 .. 10)
yaw_rate_kd: 0.0             # [(rad/s) s/(rad/s)] derivative gain on the measured yaw rate (0 .. 2)
yaw_rate_correction_max: 0.5   # [rad/s] the inner yaw-rate PID's output is bounded to +- this (0 .. 5)
velocity_feedforward: 1.0    # [-] desired velocity fed straight to the mixer; the PIDs correct the rest (0 .. 2)

# --- limits and guidance in AUTO (live) ---------------------------------------------
max_speed: 0.4               # [m/s] surge limit (0 .. 2); the paper's data: 0.24 +- 0.16 m/s
max_reverse_speed: 0.1       # [m/s] astern limit (0 .. 1); 0: never reverse. Small: the hull steers badly astern, but holding off the back wall against the wind needs some
min_approach_speed: 0.05     # [m/s] surge floor while tracking so the boat does not stall short (0 .. 0.5)
max_yaw_rate: 0.6            # [rad/s] yaw-rate limit (0 .. 3)
slowdown_radius: 1.5         # [m] speed cap falls linearly towards 0 inside this distance (0 .. 20)
arrival_radius: 0.2          # [m] inside: creep onto the goal and align with its yaw (0 .. 5)
arrival_hysteresis: 0.1      # [m] leave that holding only beyond arrival_radius + this (0 .. 2)
full_speed_angle: 0.35       # [rad] heading error up to which full surge is allowed (0 .. pi)
turn_in_place_angle: 1.0     # [rad] heading error from which surge is 0: turn in place (0 .. pi), > full_speed_angle
behind_hysteresis: 0.35      # [rad] goal within this of dead astern: keep the turn direction, no dithering (0 .. 1)

# --- mixer: v = alpha (T_r + T_l), omega = beta (T_r - T_l), T in [-1, 1] (live) ---
alpha: 1.1                   # [m/s] half the surge speed at full effort on both thrusters (0.01 .. 10); identified on the simulator: symmetric effort 0.2-0.5 gives 0.53-1.13 m/s (re-identify on the boat)
beta: 0.6                    # [rad/s] half the yaw rate at full differential effort (0.01 .. 10); identified on the simulator: differential effort 0.2-0.5 gives 0.25-0.57 rad/s
surge_quadratic: 0.0          # [s/m] thrust curve: the mixer feeds v (1 + this |v|) to the surge equation (0 .. 10); quadratic over linear drag, 0: the paper's linear model
yaw_quadratic: 0.0            # [s/rad] thrust curve: the same for omega in the yaw equation (0 .. 10); 0: linear
reverse_ratio: 1.0            # [-] thrust curve: reverse over forward thrust at the same PWM offset (0.1 .. 2); reverse thrust is divided by it, 1: symmetric
thrust_expo: 0.0              # [-] thrust curve: the thrusters' thrust over PWM offset x is (1 - e) x + e x^2 (0 .. 1, ArduPilot MOT_THST_EXPO); the mixer inverts it. 0: linear, as the simulator's thrusters; measure the boat's with the bollard test (docs/commissioning.md)
saturation_policy: "preserve_yaw"  # [-] preserve_yaw (cut surge, keep turning), scale (keep curvature) or clip

# --- PWM to the ESCs, CLIP range (live) ---------------------------------------------
pwm_neutral: 1500            # [us] no thrust (800 .. 2200)
pwm_forward_span: 400        # [us] added at effort +1 (1 .. 1000)
pwm_reverse_span: 400        # [us] removed at effort -1 (1 .. 1000)
pwm_min: 1100                # [us] CLIP lower bound (800 .. 2200), <= pwm_neutral
pwm_max: 1900                # [us] CLIP upper bound (800 .. 2200), >= pwm_neutral
pwm_deadband: 25             # [us] ESC deadband each side of neutral (0 .. 200): a nonzero effort starts at its edge, so small efforts still thrust (0: no compensation); the simulator's ESCs have 25 us (measure the boat's)

# --- MANUAL mode: cmd_vel (teleop_twist_keyboard, joystick), mixed open loop (live) ---
manual_max_speed: 0.5        # [m/s] cmd_vel linear.x clipped to +- this (0 .. 2)
manual_max_yaw_rate: 0.8     # [rad/s] cmd_vel angular.z clipped to +- this (0 .. 3)
manual_timeout: 0.5          # [s] no cmd_vel for this long -> neutral, a dead-man (0.01 .. 5)

# --- staleness (live) ---------------------------------------------------------------
goal_timeout: 1.0            # [s] dock_goal older than this -> neutral (0.01 .. 10); NDPE runs at ~6 Hz
odom_timeout: 0.1            # [s] odometry older than this -> neutral (0.005 .. 5); the T265 sends 200 Hz
future_tolerance: 0.05       # [s] an input stamped further ahead of now than this is rejected (0 .. 1)
pid_max_dt: 0.5              # [s] a gap between cycles longer than this restarts the PIDs' D term (0.01 .. 5)
