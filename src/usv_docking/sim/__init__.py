"""The simulated water world behind ``sim.launch``: no boat, dock or lake needed.

Pure library (numpy; OpenCV only in :mod:`~usv_docking.sim.render` and
:mod:`~usv_docking.sim.gallery`), no rospy, time always passed in:

* :mod:`~usv_docking.sim.config`: every parameter, its unit and range; the
  validating loader of ``config/sim_boat.yaml`` and ``config/sim_world.yaml``.
* :mod:`~usv_docking.sim.dynamics`: 3-DOF USV dynamics, thrusters from PWM,
  wind, current, waves, hull-dock contact.
* :mod:`~usv_docking.sim.variation`: the boat varied per trial (mass, thrust
  curve, reverse ratio, yaw damping, thruster lag) within a real hull's ranges.
* :mod:`~usv_docking.sim.camera`: the equidistant fisheye, its mount, camera_info.
* :mod:`~usv_docking.sim.world`: the U dock (frame D) and seeded scenes.
* :mod:`~usv_docking.sim.render`: mono8 848x800 frames of a scene.
* :mod:`~usv_docking.sim.vio`: T265-like odometry with drift and faults.
* :mod:`~usv_docking.sim.simulation`: all of it behind one clock
  (:class:`~usv_docking.sim.simulation.Simulation`), what a node drives.

Nothing is imported here, so ``import usv_docking.sim.dynamics`` works without OpenCV.
"""
