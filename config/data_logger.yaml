# data_logger_node private parameters (~name); load config/frames.yaml first
# (world_frame, base_frame, base_in_pose_frame). dataset_label_bag reads the same
# file, so a bag labeled later is paired and filtered exactly as live.
# Defaults are also in usv_docking.dataset.pairing.DEFAULTS (a test keeps the two equal).
# Units in [brackets].

# --- output ---------------------------------------------------------------------
output_dir: "~/usv_docking/data"  # [-] dataset folder; every dock marking starts scene_NNN inside it
resume: false                # [-] true: reopen the newest scene of output_dir (repaired after a crash,
                             #     numbering continued) with its own dock pose, instead of marking a new one
autostart: true              # [-] record from start-up; false: wait for the ~start service
flush_interval: 1.0          # [s] labels.csv and images/ are fsync'd at least this often (a power cut loses at most this)
fsync_images: true           # [-] fsync every image before it is renamed into place
png_level: 1                 # [-] zlib level 0..9 of the lossless PNGs (1: OpenCV's speed setting, zlib 1 + RLE, the fastest; dataset/png.py)

# --- pairing (message_filters ApproximateTimeSynchronizer) --------------------------
slop: 0.005                  # [s] largest |image stamp - odometry stamp| of a pair (0 .. 1): one odometry
                             #     period at 200 Hz, so the nearest sample (<= 2.5 ms away) always pairs
sync_queue_size: 150         # [messages per input] 150 = 0.75 s of 200 Hz odometry: covers the image latency
queue_size: 30               # [pairs] worker queue (1 s of 30 Hz images); when full the oldest pair is
                             #     dropped, counted as queue_drops and warned about

# --- dock pose W_T_D -------------------------------------------------------------
dock_source: first_odometry  # first_odometry: the first confident odometry pose (the paper: the boat starts docked);
                             # param: ~dock_pose; service: only when ~mark_dock is called.
                             # ~mark_dock works in every mode and starts a new scene.
# dock_pose: [0.0, 0.0, 0.0] # [m, m, rad] W_T_D in world_frame; no default: required when dock_source is param

# --- pair filters (usv_docking.dataset.labels.LabelerConfig; null switches a filter off) ---
filters:
  image_encoding: mono8      # [-] the only encoding accepted (the T265 fisheye)
  image_width: 848           # [px] expected image width; null accepts any (a scene keeps its first size)
  image_height: 800          # [px] expected image height
  max_position_variance: 0.05  # [m^2] largest x/y pose variance: realsense-ros writes 0.01 at high,
                             #     0.1 at medium, 1 at low tracker confidence, so 0.05 keeps high only
  max_yaw_variance: 0.05     # [rad^2] largest yaw variance (same scaling)
  allow_unknown_covariance: true  # [-] accept odometry whose covariance is absent or marked unknown (-1)
  max_abs_skew: 0.05         # [s] largest |image - odometry stamp| (slop already bounds it)
  max_distance: 12.0         # [m] largest base_link-to-dock distance kept
  min_translation: 0.05      # [m] keep a pair only if base_link moved this far ...
  min_yaw: 0.05              # [rad] ... or turned this much since the last kept pair (both 0: filter off)
