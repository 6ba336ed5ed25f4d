# Dataset augmentation for `dataset_augment` (usv_docking.dataset.augment).
#
# The paper's six imgaug families. Each enabled family writes `copies`
# augmented copies of every source image into its own scene folder
# (<out>/<scene>__<family>/); every [lo, hi] range is sampled uniformly, once
# per image. The label of a copy is the label of its source, unchanged: only
# photometric operations are used here, never flips, crops, rotations or
# shifts, because moving pixels moves the dock in the image and would make the
# carried-over label dT wrong.
#
# Reproducible: the same input, this file and --seed give byte-identical
# output images, whatever --workers is.

# Augmented copies per family and source image.
copies: 1
# zlib level of the written PNGs (0-9; lossless at every level; 2-9 use libpng's adaptive filters, slower than the logger's 1).
png_level: 6

families:
  # Sensor noise: additive Gaussian noise, standard deviation [grey levels, of 0-255].
  gaussian_noise:
    enabled: true
    scale: [5.0, 20.0]

  # Dead pixels / transmission loss: this fraction of pixels set to black [0-1].
  pixel_dropout:
    enabled: true
    p: [0.01, 0.05]

  # A fast-moving or rolling boat: linear motion blur.
  motion_blur:
    enabled: true
    k: [3, 11]          # kernel size [px] (>= 3)
    angle: [0, 360]     # blur direction [deg]

  # "Saturation and brightness" of water and dock. The fisheye is mono8, where
  # colour saturation does not exist; what a saturation change does to a grey
  # image is change the contrast between water and dock, so it is a gamma
  # contrast change here, combined with a brightness gain.
  saturation_brightness:
    enabled: true
    brightness: [0.6, 1.4]   # multiplicative gain [-]
    gamma: [0.6, 1.6]        # gamma of the contrast curve [-] (< 1 brighter mid-tones, > 1 darker)

  # Fog: imgaug's Fog cloud layer, blended in with this opacity [0-1].
  fog:
    enabled: true
    alpha: [0.5, 1.0]

  # Rain: imgaug's Rain (streaks drawn over the image).
  rain:
    enabled: true
    nb_iterations: [1, 3]    # rain layers
    drop_size: [0.01, 0.02]  # drop size [imgaug's relative units, 0-1]
    speed: [0.04, 0.20]      # streak length [imgaug's relative units, 0-1]
