# The dock as a model: the simulator draws it, the keypoint labeller projects its
# corners, the estimator fits its pose to them. Loaded and validated by
# usv_docking.dock_model.load_dock_model. A user with another dock edits this file
# (and retrains: the estimator learns this dock's corners).
#
# Dock frame D (DESIGN.md): the pose base_link has when the boat sits docked; x points
# INTO the dock, y left, z up, origin at the water line in the centre of the docking
# area. The grid's rows run along +x of D (row 0 is the open side), its columns from +y
# (left) to -y; '#' is a floating block, '.' open water. The docking area is the open
# cells, centred on D's origin.

frame: dock                      # [-] tf frame name of D
block_size: 0.5                  # [m] paper: 16 floating 0.5 m blocks
freeboard: 0.3                   # [m] estimate: a 0.5 m float cube rides with ~0.2 m draft
grid:                            # paper: 2.5 x 2.5 m U, docking area 1.5 x 1.5 m open on one side
  - "#...#"
  - "#...#"
  - "#...#"
  - "#####"
  - "#####"
