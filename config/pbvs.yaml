# pbvs_node: the dock filter, the docking supervisor and the hull / dock
# geometry. Loaded as the node's private parameters (~filter/..., ~supervisor/...,
# ~geometry/..., ~node/...) and validated by usv_docking.pbvs.load_pbvs_config:
# a missing key takes the default in the code (a test keeps this file and the
# code in step), an unknown key or an out-of-range value stops the node with
# one clear error. Each line: value, [unit], meaning. Angles in radians
# (REP-103), degrees in the comment. Frames: W = world (T265 odometry frame),
# B = base_link, D = dock (the pose base_link has when docked, x into the dock).
# Rationale for every value: docs/pbvs.md.

filter:
  # every_frame: the paper's "last single-frame", every accepted estimate updates
  # the dock belief W_T_D (default). first_estimate: the paper's "first
  # single-frame", the belief is frozen once initialised (init_count: 1 for a
  # literal single frame).
  mode: every_frame
  # Initialisation: this many estimates, stamped within init_window, that agree
  # with one of them within the spreads start the belief at their median.
  init_count: 3                  # [-]
  init_window: 3.0               # [s]
  init_spread_position: 0.5      # [m]
  init_spread_yaw: 0.26          # [rad] 15 deg
  # ...or within this squared Mahalanobis distance of it under both covariances:
  # far estimates with an honest metre of sigma start a coarse belief, which the
  # nearer, surer ones then refine (0: the spreads only).
  init_chi2: 7.81                # [-] 95 %, 3 dof
  # Random-walk process noise: lets the belief follow the slow VIO drift of W.
  process_noise_position: 0.001  # [m^2/s] sigma grows 0.1 m in 10 s without estimates
  process_noise_yaw: 1.0e-5      # [rad^2/s] sigma grows 0.6 deg in 10 s
  # Estimates with an all-zero covariance ("unknown") get these sigmas.
  default_sigma_position: 0.3    # [m]
  default_sigma_yaw: 0.1         # [rad] 5.7 deg
  # Floor added to every estimate's covariance, so an over-confident network
  # cannot freeze the filter or make the chi2 gate reject everything.
  min_sigma_position: 0.03       # [m]
  min_sigma_yaw: 0.01            # [rad] 0.6 deg
  # Gate 1: the estimate's own uncertainty (covariance of `relative`). Only what
  # carries no information is refused: the estimator's sigma is 3 m at 10 m and
  # 5.2 m at 12 m, the farthest docking start (its range term, 3 m (d/10)^3), and
  # an honest sigma is weighed by the Kalman gain, not refused.
  max_sigma_position: 6.0        # [m] on x or y
  max_sigma_yaw: 0.35            # [rad] 20 deg
  max_position_trace: 72.0       # [m^2] var(x) + var(y): both at max_sigma_position
  max_range: 15.0                # [m] NDPE trained on 3.29 +- 2.01 m; beyond this it extrapolates
  # Gate 2: chi-square test of the innovation under P + R, 3 dof.
  chi2_threshold: 11.34          # [-] 99 % (7.81: 95 %)
  # Gate 3: jump bound against the belief, whatever the covariances say.
  max_jump_position: 0.75        # [m] catches the 1 m outliers
  max_jump_yaw: 0.35             # [rad] 20 deg, catches the 30 deg outliers
  # ...widened to this many sigmas of the innovation (P + R) where that is more:
  # a coarse belief or a vague estimate is judged by the chi2 gate (0: fixed).
  jump_sigmas: 3.0               # [-]
  # Timing: stamps are image stamps, t is the node's clock.
  max_estimate_age: 1.0          # [s] older at arrival -> rejected (too_old)
  future_tolerance: 0.1          # [s] stamped further ahead -> rejected (future)
  # Hold: the belief is kept but flagged; the supervisor aborts if it lasts.
  hold_after_rejections: 10      # [-] consecutive rejections (~1.7 s at the paper's 6 Hz)
  stale_timeout: 2.0             # [s] no accepted estimate for this long
  # Recovery: this many jump/chi2 rejections within recover_window that agree
  # with each other (within the spreads, or within recover_chi2 of their median
  # under their own covariance) re-initialise the belief (e.g. a VIO pose jump).
  recover_count: 6               # [-] ~1 s at 6 Hz
  recover_window: 3.0            # [s]
  recover_chi2: 6.25             # [-] 90 %, 3 dof
  recover_spread_position: 0.3   # [m]
  recover_spread_yaw: 0.15       # [rad] 8.6 deg
  # Only sure estimates count towards recovery: vague ones agree with each other
  # under their own covariance wherever they land, and a network that is
  # consistently wrong while the dock sits at the edge of its view would move
  # the belief (seen with the NDPE turning at the pre-dock point).
  recover_max_sigma_position: 0.35  # [m] on x or y (covariance floor included)
  recover_max_sigma_yaw: 0.12       # [rad] 6.9 deg
  # A dock hint (the Dock action's use_hint) starts the belief with these sigmas;
  # the estimates then refine it.
  hint_sigma_position: 1.0       # [m]
  hint_sigma_yaw: 0.26           # [rad] 15 deg

supervisor:
  # Pre-dock point P on the dock axis, this far outside the opening (x = -0.75
  # in D), i.e. at x = -3.25 in D: far enough out for the hull to turn in place
  # clear of the dock (the code checks P is outside the commit line, x = -2.02).
  predock_distance: 2.5          # [m]
  predock_radius: 0.4            # [m] APPROACH -> ALIGN; must exceed the controller's arrival_radius (0.2)
  realign_radius: 1.0            # [m] ALIGN -> APPROACH when drifted this far from P
  align_heading_tol: 0.26        # [rad] 15 deg: ALIGN -> FINAL below this heading error...
  align_lateral_tol: 0.4         # [m] ...and within this of the axis
  # FINAL: carrot on the axis this far ahead of the boat, saturating at the
  # final goal, final_goal_inset inside D (the controller stops within its
  # arrival radius short of the goal; the hull has 0.2 m to spare fore and aft).
  final_lookahead: 1.0           # [m]
  final_goal_inset: 0.0          # [m] the area centre: controller_node creeps onto its goal, and wind or coasting can only push the hull further in
  # Integral line-of-sight: the carrot moves across the axis by ki * integral of
  # the cross-track error (at most max), so a crosswind is crabbed against.
  final_cross_track_ki: 0.1      # [1/s] 0: pure pursuit
  final_cross_track_max: 0.4     # [m]
  # TRACK -> APPROACH when the boat is this far off the axis or this far off the
  # dock's heading for final_misalign_time before the commit line. Past it (no
  # room to turn), a drift is left to the line-of-sight guidance; a boat carried
  # further off the axis than the dock's outer edge backs out (BACK_OUT).
  final_max_lateral: 0.55        # [m]
  final_max_heading: 0.7         # [rad] 40 deg
  final_misalign_time: 0.5       # [s]
  # The last metres run on VIO: within this of D (in FINAL and DOCKED) the dock
  # belief is frozen. Close up the camera sees only part of the dock, while VIO
  # drifts centimetres over 2.5 m. 0: never freeze.
  final_freeze_distance: 2.5     # [m]
  turn_clearance: 0.1            # [m] commit line = mouth - turning radius (0.674 m) - this
  # TRACK -> HOLD (goal = own pose), and DOCKED holds still, while this many
  # consecutive estimates are rejected: the belief may be wrong, the blocks are close.
  final_pause_rejections: 3      # [-] 0: never
  # A stall past the commit line (moving less than stall_progress along the axis
  # in stall_time, not docked). With at most push_max_to_go left: PUSH (goal
  # push_distance ahead: more thrust than the creep onto a goal that wind or
  # current holds up), back to TRACK on progress or after push_time. Further
  # out, wedged at the mouth: BACK_OUT astern (goal backout_distance behind the
  # boat) to the commit line, then APPROACH again; a back-out that has not got
  # there in backout_timeout approaches again from where it is. A stall never
  # moves the dock belief.
  stall_time: 3.0                # [s] 0: never
  stall_progress: 0.03           # [m]
  push_max_to_go: 0.6            # [m]
  push_distance: 0.5             # [m]
  push_time: 3.0                 # [s]
  backout_distance: 0.15         # [m] < the controller's arrival_radius (0.2 m), so it creeps astern
  backout_timeout: 30.0          # [s]
  # DOCKED: footprint inside the area with docked_margin to spare and heading
  # error below docked_heading_tol, continuously for docked_dwell.
  docked_margin: 0.0             # [m] the trials' rule (footprint fully inside); in the simulator the bow settles 2 cm off the back wall
  docked_heading_tol: 0.26       # [rad] 15 deg (the success rule allows 20)
  docked_dwell: 1.0              # [s]
  # DOCKED holds its goal this much further in than the final goal: the hull
  # comes to rest short of a goal, and resting at the area's stern edge a gust
  # pushed it out (oracle, seed 112, wind 3.9 m/s: 2.8 cm astern of the area
  # 3 s after DOCKED). More than controller.yaml's arrival_radius (0.2 m), so
  # the hull creeps on from where DOCKED is declared: at 0.15 m the goal lay
  # inside that radius (NDPE seed 108 rested 1 cm astern). Beyond the back
  # wall in truth, the wall stops it.
  docked_hold_inset: 0.25        # [m]
  # SEARCH: turn in place (goal yaw search_yaw_step ahead, CCW) until the dock
  # is seen; false: command nothing.
  search_spin: true
  search_yaw_step: 0.5           # [rad] 29 deg
  # Aborts.
  search_timeout: 120.0          # [s] no dock found (0: never)
  hold_abort_timeout: 15.0       # [s] filter on hold this long while docking: forget the belief and SEARCH again
                                 #     (ABORTED past the commit line or after hold_research_max re-searches)
  hold_research_max: 3           # [-] re-searches after long holds before ABORTED (0: abort at once)
  docking_timeout: 300.0         # [s] not docked this long after start (0: never)

geometry:
  hull_length: 1.1               # [m] paper: USV 1100 mm
  hull_width: 0.78               # [m] paper: USV 780 mm
  hull_center_x: 0.0             # [m] footprint centre ahead of base_link (base_link = hull centre, frames.yaml)
  area_length: 1.5               # [m] paper: docking area 1500 mm (along the axis, x in [-0.75, 0.75] of D)
  area_width: 1.5                # [m] paper: docking area 1500 mm (across, y in [-0.75, 0.75] of D)
  footprint_length: 2.5          # [m] paper: dock footprint 2500 mm
  footprint_width: 2.5           # [m] paper: dock footprint 2500 mm
  success_max_heading_error: 0.349066  # [rad] 20 deg: the trials' success rule

node:
  rate_hz: 10.0                  # [Hz] supervisor cycle, tf2 world->dock / world->dock_goal, DockingState
  dock_frame: dock               # [-] tf2 child frame of the filtered W_T_D
  goal_frame: dock_goal          # [-] tf2 child frame of the goal (controller_node's goal_frame)
  autostart: false               # [-] start docking at launch instead of waiting for the start service
  reset_filter_on_start: true    # [-] forget the dock belief on every start (first_estimate: a new first estimate)
