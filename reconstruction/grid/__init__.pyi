# The public names of reconstruction.grid (read by lazy_loader at import and by type checkers).
__all__ = [
    "DEFAULT_MAX_GAP_PX",
    "KRIGING_KERNELS",
    "METHODS",
    "GridSpec",
    "KrigingParams",
    "distance_to_samples",
    "fit_kriging",
    "reconstruct",
    "reconstruct_biharmonic",
    "reconstruct_cubic",
    "reconstruct_kriging",
    "reconstruct_linear",
    "reconstruct_nearest",
    "reconstruct_rbf",
]

from ._biharmonic import reconstruct_biharmonic
from ._gridspec import GridSpec
from ._kriging import KRIGING_KERNELS, KrigingParams, fit_kriging, reconstruct_kriging
from ._nearest import reconstruct_nearest
from ._rbf import reconstruct_rbf
from ._reconstruct import METHODS, reconstruct
from ._samples import DEFAULT_MAX_GAP_PX, distance_to_samples
from ._triangulation import reconstruct_cubic, reconstruct_linear
