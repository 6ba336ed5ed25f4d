"""The docking loop as a library, faster than real time: plant, estimates, PBVS core, cascade, mixer.

:mod:`usv_docking.loop.closed_loop` (:class:`~usv_docking.loop.closed_loop.ClosedLoop`,
one trial), :mod:`usv_docking.loop.estimates` (the oracle's noise model and the
NDPE's measured error statistics), :mod:`usv_docking.loop.starts` (the named
start sets ``dev`` and ``heldout``). It sits above the simulator and the
libraries it composes (geometry → pbvs, control → sim → loop) and below the
nodes; ``make bench-loop`` runs it over a start set. No rospy.
"""
