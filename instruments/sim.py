"""The simulated instrument: piezo stage and probe as pure, compiled step functions.

The plant is shared by :class:`instruments.direct.DirectStage` (in-process) and the simulated
CAN stage node, so both execute the very same physics.  State and parameters are flat
float64 arrays so that the step can run inside compiled tick loops.

``plant_step(state, params, x_set_nm, y_set_nm, noise, kernel, sdata, sparams, out3)``
advances the plant one control period and writes the *measured* ``(x_nm, y_nm, z_nm)`` into
``out3``; it returns False when the tip's actual position is off the sample surface.
``noise`` holds ``N_NOISE`` standard normal draws for that tick (the caller owns the random
generator, so runs are reproducible and the step stays pure).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numba import njit

from spm_scan.errors import check_positive

__all__ = ["N_NOISE", "PlantConfig", "plant_arrays", "plant_step"]

#: standard normal draws consumed per tick: x sensor, y sensor, height
N_NOISE = 3

# parameter vector layout
P_SENSOR_NOISE = 0
P_HEIGHT_NOISE = 1
N_PARAMS = 2

# state vector layout
S_X = 0  # actual position, nm
S_Y = 1
N_STATE = 2


@dataclass(frozen=True, kw_only=True)
class PlantConfig:
    """Physical parameters of the simulated stage and probe.

    Attributes
    ----------
    sensor_noise_nm : float
        RMS noise of the position sensors, nm.
    height_noise_nm : float
        RMS noise of the height reading, nm.
    """

    sensor_noise_nm: float = 0.0
    height_noise_nm: float = 0.0

    def __post_init__(self) -> None:
        check_positive("sensor_noise_nm", self.sensor_noise_nm, allow_zero=True)
        check_positive("height_noise_nm", self.height_noise_nm, allow_zero=True)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def plant_arrays(config: PlantConfig, dt_s: float, x0_nm: float, y0_nm: float) -> tuple[np.ndarray, np.ndarray]:
    """Parameter and initial-state vectors of the plant at control period ``dt_s``."""
    check_positive("dt_s", dt_s)
    params = np.zeros(N_PARAMS)
    params[P_SENSOR_NOISE] = config.sensor_noise_nm
    params[P_HEIGHT_NOISE] = config.height_noise_nm
    state = np.zeros(N_STATE)
    state[S_X] = x0_nm
    state[S_Y] = y0_nm
    return params, state


@njit(cache=True)
def plant_step(
    state: np.ndarray,
    params: np.ndarray,
    x_set_nm: float,
    y_set_nm: float,
    noise: np.ndarray,
    kernel: object,
    sdata: np.ndarray,
    sparams: np.ndarray,
    out3: np.ndarray,
) -> bool:
    """Advance one control period; write measured (x, y, z) to ``out3``; False if off the sample."""
    state[S_X] = x_set_nm
    state[S_Y] = y_set_nm
    buf = np.empty(6)
    on = kernel(sdata, sparams, state[S_X], state[S_Y], buf)
    out3[0] = state[S_X] + params[P_SENSOR_NOISE] * noise[0]
    out3[1] = state[S_Y] + params[P_SENSOR_NOISE] * noise[1]
    if on:
        out3[2] = buf[0] + params[P_HEIGHT_NOISE] * noise[2]
    else:
        out3[2] = np.nan
    return on
