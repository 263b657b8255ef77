"""The engine: the planners on one compiled seam (:mod:`spm_scan.engine.kernel`: one tick
signature, one state prefix, the shared primitives) and the runners that drive a stage with
the laws (:func:`~spm_scan.engine.runner.run_scan`, the batch engine
:func:`~spm_scan.engine.swarm.run_climbs`).

A planner turns readings into set-points (the climb, atom tracking, the contour, the paths,
tracking); a runner steps a :class:`~instruments.stage.Stage` through it, and sinks receive
what happened as documents (:mod:`spm_scan.engine.events`: start, rows, named events, close).

Room's rule (``.importlinter``): above the laws, the instrument and reconstruction, below
records; it sees the instrument only through the :class:`~instruments.stage.Stage` contract
(and its capability protocols) and its readings, never the plant (:mod:`instruments.sim`,
:mod:`instruments.direct`), the node, the bus, the hub, the stage factory or the ground
truth.  No HDF5: results leave through sinks.
"""
