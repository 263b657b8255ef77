"""The simulated instrument: piezo stage and probe, shared by the in-process stage and the CAN node.

:class:`instruments.direct.DirectStage` (in-process) and the simulated CAN stage node run the
very same physics.  The public names are re-exported here; each lives in the module of its
concept:

* :mod:`instruments.sim.plant` -- :class:`PlantConfig` (the physical parameters, validated)
  and the scanner classes (:data:`SCANNER_CLASSES`, ``--plant NAME``; :func:`choose_scanner`
  for ``--plant auto``), each number with its source;
* :mod:`instruments.sim.drift` -- drift profiles (:func:`load_drift_profile`, CSV or JSON);
* :mod:`instruments.sim.kernels` -- the compiled plant (:func:`plant_arrays`,
  :func:`plant_step`) with the physics of one tick, and the ground-truth drift
  (:func:`drift_displacement_nm`, evaluation only).
"""

from instruments.sim.drift import MAX_DRIFT_POINTS, load_drift_profile
from instruments.sim.kernels import (
    N_NOISE,
    N_PARAMS,
    N_STATE,
    drift_displacement_nm,
    drift_max_speed_nm_s,
    plant_arrays,
    plant_response,
    plant_step,
    plant_step_into,
)
from instruments.sim.plant import (
    AUTO_MAX_FILL,
    MAX_CREEP_POLES,
    PLANT_CHOICES,
    SCANNER_ALIASES,
    SCANNER_CLASSES,
    PlantConfig,
    ScannerClass,
    choose_scanner,
    scanner_class,
    scanner_for,
)

__all__ = [
    "AUTO_MAX_FILL",
    "MAX_CREEP_POLES",
    "MAX_DRIFT_POINTS",
    "N_NOISE",
    "N_PARAMS",
    "N_STATE",
    "PLANT_CHOICES",
    "SCANNER_ALIASES",
    "SCANNER_CLASSES",
    "PlantConfig",
    "ScannerClass",
    "choose_scanner",
    "drift_displacement_nm",
    "drift_max_speed_nm_s",
    "load_drift_profile",
    "plant_arrays",
    "plant_response",
    "plant_step",
    "plant_step_into",
    "scanner_class",
    "scanner_for",
]
