"""The engine: compiled tick loops and planners that drive a stage with the laws.

A planner turns readings into set-points (the climb, atom tracking, the contour, swarms,
locks); the runner steps a :class:`~instruments.stage.Stage` through it, and sinks receive
what happened.

Room's rule (``.importlinter``): above the laws, the instrument and reconstruction, below
records; it sees the instrument only through the :class:`~instruments.stage.Stage` contract
and its readings, never the plant (:mod:`instruments.sim`, :mod:`instruments.direct`), the
node, the bus, the hub, the stage factory or the ground truth.  No HDF5: results leave
through sinks.
"""
