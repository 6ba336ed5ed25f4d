# Simulated water world: wind, current, waves, the dock, the ranges each
# scene's look is drawn from (per seed), and rendering. Loaded and validated by
# usv_docking.sim.config.load_world_config: every key is required, unknown keys
# are rejected. Each line: value, [unit], where the value comes from. Angles in
# the world frame W, counter-clockwise from +x (REP-103). Grey levels are mono8
# values 0..255 before the per-scene brightness gain.

wind:
  mean_speed: 3.36               # [m/s] paper: average wind speed over the 20 docking trials
  from_direction: 0.785          # [rad] estimate: direction the wind comes FROM (meteorological)
  gust_std: 1.0                  # [m/s] estimate: ~30 % turbulence intensity near the water at 3 m/s
  gust_time_constant: 5.0        # [s] estimate: first-order (Ornstein-Uhlenbeck) gust correlation time
  direction_std: 0.2             # [rad] estimate: ~11 deg wander of the wind direction
  direction_time_constant: 30.0  # [s] estimate: slow direction wander
  air_density: 1.18              # [kg/m^3] ideal gas at the paper's mean 26.3 degC, 1013 hPa

current:
  speed: 0.05                    # [m/s] estimate: weak lake / harbour current
  to_direction: 0.0              # [rad] direction the water flows TOWARD (oceanographic)

waves:
  roll_amplitude: 0.026          # [rad] estimate: 1.5 deg roll in light chop (paper: small, periodic)
  roll_period: 2.0               # [s] estimate: natural roll period of a 0.78 m beam hull
  pitch_amplitude: 0.017         # [rad] estimate: 1 deg pitch
  pitch_period: 1.6              # [s] estimate
  heave_amplitude: 0.01          # [m] estimate: 1 cm heave of the camera
  heave_period: 1.8              # [s] estimate

# Where scenes put the dock; its shape is config/dock.yaml.
dock:
  distance: [3.0, 8.0]           # [m] range of the dock origin's distance from the world origin (Scene.random)
  yaw: [-3.14159, 3.14159]       # [rad] range of the dock yaw in W (Scene.random)

scene:
  water_gray: [40.0, 110.0]      # [gray] estimate: dark lake water in T265 mono images
  dock_gray: [150.0, 240.0]      # [gray] estimate: white / light-grey HDPE floats
  sky_horizon_gray: [170.0, 245.0]  # [gray] estimate: bright hazy horizon
  sky_zenith_gray: [100.0, 200.0]   # [gray] estimate: darker sky overhead
  shore_gray: [30.0, 110.0]      # [gray] estimate: vegetation, hills
  building_gray: [70.0, 210.0]   # [gray] estimate: walls and roofs
  brightness: [0.7, 1.2]         # [-] global gain: auto-exposure and time of day
  sun_elevation: [0.2, 1.3]      # [rad] estimate: daytime trials, 11-75 deg
  cloudiness: [0.0, 0.8]         # [-] contrast of cloud texture in the sky
  shore_height: [0.003, 0.03]    # [rad] elevation of the low shore line (distant bank)
  hill_count: [0.0, 6.0]         # [-] hills on the panorama
  hill_height: [0.01, 0.08]      # [rad] hill height as seen from the boat
  hill_width: [0.05, 0.6]        # [rad] hill half-width (Gaussian sigma)
  tree_count: [2.0, 12.0]        # [-] tree lines
  tree_width: [0.05, 0.5]        # [rad] angular width of a tree line
  tree_height: [0.01, 0.05]      # [rad] canopy height
  building_count: [0.0, 25.0]    # [-] buildings
  building_width: [0.005, 0.06]  # [rad] angular width of a building
  building_height: [0.005, 0.05] # [rad] angular height of a building
  open_water_fraction: [0.0, 0.4]  # [-] fraction of azimuths with no shore (open horizon)

render:
  panorama_width: 4096           # [px] azimuth samples of the sky/shore/water panorama (0.09 deg each)
  panorama_height: 1024          # [px] elevation samples, -90..+90 deg (0.18 deg each, ~1.2 image px)
  map_grid_step: 4               # [px] panorama look-up computed every 4 px, then bilinear (measured < 0.05 px error)
  water_grid_step: 2             # [px] wave texture computed at half resolution, then upsampled
  wave_tile_size: 4.0            # [m] the tileable wave texture repeats every 4 m
  wave_texture_size: 256         # [px] texels across one tile (1.6 cm)
  wave_wavelength: [0.06, 0.6]   # [m] band of wavelengths in the wave texture (ripples to wind chop)
  wave_speed: 0.5                # [m/s] drift of the texture; deep-water phase speed of ~0.2-0.3 m waves
  wave_contrast: 18.0            # [gray] amplitude of the wave texture near the boat
  wave_fade_distance: 2.5        # [m] texture contrast decays as exp(-distance / this), hides aliasing
  reflection_blur: 0.012         # [rad] blur of the sky/shore reflection on the water
  water_reflectance_normal: 0.02 # [-] Fresnel reflectance of water at normal incidence (n = 1.33)
  dock_reflection: true          # [-] draw the dock's mirror image on the water
  dock_ambient: 0.6              # [-] share of dock face brightness not lit by the sun
  seam_darkening: 0.25           # [-] block outlines this much darker than the face (visible seams)
  edge_step: 0.035               # [rad] block edges are subdivided every 2 deg before fisheye projection
  vignetting: 0.3                # [-] brightness loss at the image corners (T265 lens falls off)
  noise_std: 2.0                 # [gray] sensor noise, 1-sigma
