# Simulated USV of the paper (Chu et al.): hull, thrusters, integration, contact,
# the T265 fisheye camera and the T265's VIO. Loaded and validated by
# usv_docking.sim.config.load_boat_config: every key is required, unknown keys
# are rejected. Each line: value, [unit], where the value comes from.
# "paper" = paper Table "Hardware specifications" or text; "estimate" = ours,
# reasoned in the comment. Axes REP-103 (x forward, y left, z up); base_link is
# the hull's geometric centre at the water line.

hull:
  length: 1.1                    # [m] paper: USV frame size 1100 mm
  width: 0.78                    # [m] paper: USV frame size 780 mm
  # estimate: carbon-fibre/CNC hull ~9 kg + NUC 10i7FNH 1.2 kg + 6S LiPo ~1.5 kg
  # + two 300KV direct-drive thrusters ~0.7 kg + ESCs, STM32, DC-DC, T265, wiring
  # ~1.6 kg + buoyancy/hardware ~4 kg = ~18 kg (brief: 15-25 kg).
  mass: 18.0                     # [kg] estimate (above)
  yaw_inertia: 2.7               # [kg m^2] estimate: uniform box m (L^2 + W^2) / 12 = 2.73
  added_mass_surge: 1.8          # [kg] estimate: -X_udot ~ 0.1 m for a slender hull (Fossen 2011, ch. 6)
  added_mass_sway: 9.0           # [kg] estimate: -Y_vdot ~ 0.5 m (flat-sided twin hulls)
  added_inertia_yaw: 1.0         # [kg m^2] estimate: -N_rdot ~ 0.37 Iz
  damping_surge_linear: 8.0      # [N s/m] estimate: with the quadratic term, 2 x 25 N gives 1.8 m/s top speed
  damping_surge_quadratic: 11.0  # [N s^2/m^2] estimate: hump-region resistance at Froude ~0.5
  damping_sway_linear: 20.0      # [N s/m] estimate: ~2.5x surge (lateral area 1.1 m x draft)
  damping_sway_quadratic: 40.0   # [N s^2/m^2] estimate: crossflow drag, Cd ~1 on 1.1 m x 0.07 m draft
  damping_yaw_linear: 5.0        # [N m s/rad] estimate: full differential thrust turns at ~0.9 rad/s
  damping_yaw_quadratic: 10.0    # [N m s^2/rad^2] estimate: same
  windage_area_frontal: 0.20     # [m^2] estimate: 0.78 m beam x ~0.25 m above water (deck, NUC, camera)
  windage_area_lateral: 0.30     # [m^2] estimate: 1.1 m length x ~0.27 m above water
  wind_coefficient_surge: 0.9    # [-] estimate: bluff small craft (Isherwood-type C_X ~ 0.5-1)
  wind_coefficient_sway: 1.0     # [-] estimate: bluff small craft (C_Y ~ 0.8-1.2)
  wind_centre_of_effort_x: 0.05  # [m] estimate: superstructure slightly forward (T265 mount, NUC)

thrusters:
  position_x: -0.50              # [m] paper: two thrusters at the rear end; estimate 5 cm inside the 0.55 m half-length
  lateral_offset: 0.30           # [m] estimate: each thruster 0.30 m off the centreline (0.78 m beam)
  pwm_neutral: 1500.0            # [us] paper mixer / bidirectional ESC convention: 1500 us = stop
  pwm_deadband: 25.0             # [us] estimate: typical bidirectional ESC deadband 1475-1525 us
  pwm_min: 1100.0                # [us] estimate: standard ESC full-reverse pulse
  pwm_max: 1900.0                # [us] estimate: standard ESC full-forward pulse
  max_thrust_forward: 25.0       # [N] estimate: 8-cm three-bladed prop, 300KV direct drive, capped by the 6S ESC current
  reverse_ratio: 0.7             # [-] estimate: props are pitched for forward thrust; reverse ~0.6-0.8x
  # Thrust over the PWM offset beyond the deadband, x in [0, 1]: T_max ((1 - e) x + e x^2)
  # (ArduPilot MOT_THST_EXPO). e = 1 is a fixed-pitch prop on an ESC whose RPM is linear in
  # PWM (thrust ~ RPM^2); ArduPilot's multicopter default is 0.65. Measure yours with the bollard
  # test (docs/commissioning.md).
  thrust_expo: 0.0               # [-] estimate: linear, the paper's mixer model (the simulator docking was tuned on)
  time_constant: 0.15            # [s] estimate: ESC + motor spin-up of a small direct-drive thruster

integration:
  max_substep: 0.005             # [s] estimate: RK4 substep; 200 Hz odometry => one substep per physics step

contact:
  enabled: true                  # [-] hull-dock contact on (off only for debugging)
  restitution: 0.2               # [-] estimate: soft plastic floats, the hull bounces little
  friction: 0.2                  # [-] estimate: wet HDPE against carbon fibre, Coulomb coefficient

camera:
  width: 848                     # [px] paper: fisheye image 848 x 800
  height: 800                    # [px] paper
  # A factory T265 fisheye1 calibration (realsense-ros camera_info): Kannala-Brandt
  # ("equidistant") with k1..k4, and the lens's 163 deg field of view, whose
  # image circle (~384 px radius) sits inside the frame; outside it the sensor
  # is dark. The simulator publishes exactly these on camera_info.
  fx: 284.9                      # [px] T265 factory calibration (typical unit)
  fy: 283.0                      # [px] T265 factory calibration (typical unit)
  cx: 422.0                      # [px] T265 factory calibration (typical unit)
  cy: 398.0                      # [px] T265 factory calibration (typical unit)
  distortion: [-0.014, 0.060, -0.055, 0.011]  # [-] Kannala-Brandt k1..k4 (T265 typical)
  fov_deg: 163.0                 # [deg] Intel T265 datasheet: 163 +- 5 deg; the image circle
  rate_hz: 30.0                  # [Hz] paper: "refreshed as 30 FPS"
  mount_x: 0.45                  # [m] camera ahead of base_link; config/frames.yaml base_in_pose_frame (-0.45 m)
  mount_y: 0.0                   # [m] on the centreline (paper: T265 on the front of the USV)
  mount_z: 0.25                  # [m] estimate: 3D-printed mount on the bow deck, above the water line
  mount_roll: 0.0                # [rad] level
  mount_pitch: 0.0               # [rad] level, looking forward (positive = nose down, REP-103 pitch about y)
  mount_yaw: 0.0                 # [rad] looking forward

vio:
  rate_hz: 200.0                 # [Hz] paper: T265 odometry at 200 Hz
  origin_at_start: true          # [-] T265 behaviour: camera_odom_frame is where camera_pose_frame started
  position_random_walk: 0.003    # [m/sqrt(s)] estimate: ~3 cm after 100 s standing still
  yaw_random_walk: 0.0005        # [rad/sqrt(s)] estimate: ~0.3 deg after 100 s (gyro-aided yaw is good)
  distance_drift: 0.005          # [-] 1-sigma drift per metre travelled; Intel T265 datasheet: < 1 % of path
  velocity_noise: 0.01           # [m/s] estimate: white noise on the body-frame linear twist
  angular_velocity_noise: 0.005  # [rad/s] estimate: white noise on the body-frame angular twist
  # realsense-ros 2.3.x: covariance diagonal = base * 10^(3 - tracker_confidence)
  # (pose) and base * 10^(4 - confidence) (twist); its defaults are 0.01 and 0.01.
  linear_covariance: 0.01        # [m^2] realsense-ros linear_accel_cov default
  angular_covariance: 0.01       # [rad^2] realsense-ros angular_velocity_cov default
  low_confidence_duration: 1.0   # [s] estimate: confidence stays low this long after a jump / NaN burst
  jump_rate: 0.0                 # [1/s] Poisson rate of relocalisation pose jumps (0 = off)
  jump_position_std: 0.3         # [m] 1-sigma size of a jump, per axis (estimate from T265 relocalisation reports)
  jump_yaw_std: 0.05             # [rad] 1-sigma yaw of a jump
  nan_rate: 0.0                  # [1/s] Poisson rate of NaN bursts (0 = off)
  nan_duration: 0.1              # [s] length of a NaN burst
  dropout_rate: 0.0              # [1/s] Poisson rate of USB dropouts, no message at all (0 = off)
  dropout_duration: 0.5          # [s] length of a dropout
  # Scheduled faults, in simulated seconds: {kind: jump|nan|dropout, time: s,
  # duration: s (nan, dropout), dx: m, dy: m, dyaw: rad (jump)}.
  schedule: []                   # [-] none by default
