"""The simulated instrument: piezo stage and probe as pure, compiled step functions.

The plant is shared by :class:`instruments.direct.DirectStage` (in-process) and the simulated
CAN stage node, so both execute the very same physics.  State and parameters are flat
float64 arrays so that the step can run inside compiled tick loops.

``plant_step(state, params, x_set_nm, y_set_nm, noise, kind, sdata, sparams, out3)``
advances the plant one control period and writes the *measured* ``(x_nm, y_nm, z_nm)`` into
``out3``; it returns False when the tip's actual position is off the sample surface.
``noise`` holds ``N_NOISE`` standard normal draws for that tick (the caller owns the random
generator, so runs are reproducible and the step stays pure).

Physics of one tick
-------------------
Both lateral axes carry the same parameters and are independent (no cross-coupling).  For
each axis, in this order:

1. **Command.**  The set-point ``u`` is clipped to ``[travel_min_nm, travel_max_nm]`` and,
   when ``dac_bits > 0``, quantised by a ``dac_bits`` DAC spanning the travel: code
   ``c = round((u - travel_min) / q)`` with LSB ``q = (travel_max - travel_min) / 2**dac_bits``,
   ``c`` limited to ``0 .. 2**dac_bits - 1`` (so, as on a real converter, full scale is one LSB
   short of ``travel_max``).  A NaN set-point holds the previous command.  The y axis has
   the same window unless ``travel_y_nm`` gives its own, of the same width
   (:func:`~instruments.factory.fit_travel` sets it around a sample whose x and y spans lie
   farther apart than the travel, a whole number of LSBs from the x window, so that both
   axes share one DAC grid).
2. **Hysteresis** (optional, Bouc-Wen with exponent 1, applied to the piezo input):
   ``w = u - h`` with ``dh = alpha du - beta |du| h - gamma du |h|`` (``alpha`` dimensionless,
   ``beta``, ``gamma`` in 1/nm).  The model is rate independent, so the command step of each
   tick is integrated *exactly* along ``u`` (it is piecewise linear in ``h``), whatever its size.
3. **Creep** (optional, linear, DC gain 1): a bank of first-order low-pass copies ``f_k`` of
   ``w`` with decade-spaced time constants ``tau_k = creep_tau_min_s * 10**k``
   (``k = 0 .. creep_decades - 1``); the drive is ``m = w - g * sum_k (w - f_k)`` with
   ``g = creep_per_decade``.  After a step the stage first moves ``1 - g * creep_decades`` of
   the step and then creeps about ``g`` of it per decade of time, the logarithmic creep law of
   piezo actuators, until the slowest pole has settled (then ``x = w`` again).
4. **Dynamics**: ``x'' + 2 zeta w0 x' + w0**2 x = w0**2 m``, ``w0 = 2 pi f0_hz``, discretised
   exactly for a zero-order hold on ``m`` over the control period: ``[x, v] <- Phi [x, v] +
   Gamma m`` with ``Phi = expm(A dt)`` and ``Gamma = int_0^dt expm(A s) ds B`` (computed once
   by :func:`plant_arrays` with :func:`scipy.linalg.expm`).  ``f0_hz = inf`` (or 0) is the
   ideal stage: ``x = m`` exactly, velocity 0.

Then the probe: the surface kernel is evaluated at the **actual** position.  Off the sample
the step returns False and ``z`` is NaN (the z filter holds).  On the sample, the height goes
through the z-feedback lag, a first-order low pass of bandwidth ``z_bandwidth_hz`` discretised
exactly, ``z <- z + (1 - exp(-2 pi f dt)) (S - z)`` (``inf`` = no lag); the filter starts
settled at the height under the first on-sample position.  Measured values:
``x_meas = x + sensor_noise_nm * n0``, ``y_meas = y + sensor_noise_nm * n1``,
``z_meas = z + height_noise_nm * n2``.  An **open-loop** stage (``open_loop = True``: no
position sensor, the tube scanner of STM) reads its applied command instead of ``x``:
``x_meas = u + sensor_noise_nm * n0`` (``u`` the clipped, quantised command of step 1), so
the controller does not see the stage's own dynamics, hysteresis or creep.

**Sample drift** (optional: thermal drift, creep of the sample mount).  The sample moves under
the tip by a displacement ``d(t)`` and the probe reads ``S(x - d_x(t), y - d_y(t))`` at the
actual stage position ``(x, y)``; ``t = S_TICK * dt_s`` is the plant's own clock (the time of
the reading, as recorded in the scan rows).  The position sensors measure the stage, not the
sample, so the controller sees the drift only through the heights.  ``d(t)`` is the sum of

* a velocity ``v0 = drift_nm_s`` turning at ``w = drift_turn_rad_s`` (the paper's omega_t,
  Fig. 7): ``v(t) = R(w t) v0``, integrated exactly, ``d = [[sin wt, cos wt - 1],
  [1 - cos wt, sin wt]] v0 / w`` (``d = v0 t`` for ``w = 0``);
* a measured profile ``drift_profile``: displacement breakpoints ``(t_s, dx_nm, dy_nm)``
  interpolated linearly and held at the first and last value outside their span
  (:func:`load_drift_profile` reads them from CSV or JSON).

Without drift the kernel is evaluated at ``(x, y)`` exactly as before.
:func:`drift_displacement_nm` is ``d(t)`` for evaluation (ground truth, never the controller).

Scanner classes (:data:`SCANNER_CLASSES`) and their sources
------------------------------------------------------------
A user picks a scanner for the job: a long-range flexure for a 10 um overview, a short one
for nanostructures, an STM tube for atoms.  One instrument cannot serve every scale: the
100 um flexure's 95 pm DAC step and 0.3 nm sensor noise are 5 px and 15 px of an STM image
at 0.02 nm/px.  The documented classes (``--plant NAME``; ``realistic`` is the 100 um one):

=================  =========  =====  ====  ====  =======  ========  ========  =====  ======
class              travel     f0     zeta  bits  DAC LSB  xy noise  z noise   z bw   loop
=================  =========  =====  ====  ====  =======  ========  ========  =====  ======
``flexure-100um``  0..100 um  1 kHz  0.05  20    95 pm    0.3 nm    0.1 nm    1 kHz  closed
``flexure-10um``   0..10 um   2 kHz  0.05  20    9.5 pm   0.03 nm   0.03 nm   2 kHz  closed
``tube-1um``       +-0.5 um   5 kHz  0.02  20    0.95 pm  0.002 nm  0.002 nm  1 kHz  open
``ideal``          +-100 um   none   --    --    0        0         0         none   exact
=================  =========  =====  ====  ====  =======  ========  ========  =====  ======

(xy noise: RMS position noise per sample; z noise: RMS height noise; z bw: z-feedback
bandwidth.)

Hysteresis and creep are off in every class (closed-loop: the servo removes them; the
open-loop tube: see below) and can be switched on with the open-loop values of the module
(``ScannerClass.plant(hysteresis=True, creep=True)``, scaled to the class's travel).

``auto`` (:func:`choose_scanner`, :func:`scanner_for`, :meth:`PlantConfig.for_sample`)
takes the smallest class whose travel covers the image with margin: the image's larger side
at most :data:`AUTO_MAX_FILL` (a fifth) of the travel, the room a user leaves to place the
frame and to take the overview it is zoomed from, and, for a tube, to stay in the
near-linear middle of the stroke where one calibrated sensitivity holds.  If no class
covers it with that margin, the smallest class that covers it at all (the 100 um flexure
for a 20-100 um image); wider than every travel is an error.  A 256 x 256 image gets the
100 um flexure at 39 nm/px (10 um), the 10 um flexure at 1 nm/px (256 nm) and the tube at
0.02 nm/px (5 nm).  The chosen class is named in the plant (:attr:`PlantConfig.scanner`),
so the scan record's ``/entry/instrument`` holds its name and every parameter.

``flexure-100um`` (:meth:`PlantConfig.realistic`): a closed-loop XY flexure
nanopositioner of 100 um travel with capacitive sensors, as used under AFM samples:

- ``f0_hz = 1000``: first lateral resonance.  Piezo tube scanners sit at about 1-10 kHz,
  flexure-guided XY stages at about 0.3-3 kHz, lower for longer travel and with load
  (Devasia, Eleftheriou and Moheimani, "A survey of control issues in nanopositioning",
  IEEE Trans. Control Syst. Technol. 15(5), 2007); 1 kHz is typical of a loaded 100 um stage.
- ``damping_ratio = 0.05`` (Q = 10): undamped piezo structures have zeta of about 0.01-0.1
  (sharp, lightly damped resonances, same survey).
- travel ``0 .. 100 000 nm``: 100 um, unipolar like most closed-loop flexure stages, so that
  images placed at the origin (the project's convention) up to 100 um wide are inside it.
- ``dac_bits = 20``: digital piezo controllers use 16-20-bit (and wider) converters; 20 bits
  over 100 um is an LSB of 0.095 nm, below the sensor noise, as a design should be.
- ``sensor_noise_nm = 0.3`` RMS per sample: capacitive sensors resolve about 0.05-0.5 nm RMS at
  kHz bandwidth over such ranges (Fleming, "A review of nanometer resolution position sensors:
  operation and performance", Sens. Actuators A 190, 2013).  The noise is white, one
  independent draw per control period: it is the RMS at the control bandwidth, so scale it if
  ``dt_s`` departs much from about 0.1-1 ms.  It is a measurement noise only (the stage's own
  servo is not modelled, so the noise does not move the actual position).
- ``height_noise_nm = 0.1`` RMS: the z noise floor of a conventional AFM in air is about
  0.03-0.3 nm RMS.
- ``z_bandwidth_hz = 1000``: conventional AFM topography (z) feedback loops close at about
  0.5-5 kHz, limited by the z piezo resonance and the cantilever.
- Hysteresis and creep are **off**: a closed-loop stage's sensor feedback removes them to
  well below a percent.  ``realistic(hysteresis=True, creep=True)`` switches on the
  *open-loop* values: hysteresis of about 10-15 % of the stroke for a full-range sweep
  (Physik Instrumente, "Piezoelectrics in Positioning" tutorial: open-loop hysteresis 10-15 %
  of the commanded motion; Bouc-Wen modelling of piezo actuators: Low and Guo, J.
  Microelectromech. Syst. 4(4), 1995; Rakotondrabe, IEEE Trans. Autom. Sci. Eng. 8(2), 2011),
  here ``alpha = 0.3``, ``beta = gamma = 2e-5 / nm`` (a full +-50 um sweep gives a loop
  about 11 % of the stroke wide; smaller sweeps give thinner loops, as real piezos do; the
  model's output ``u - h`` also falls about 14 % short of the commanded stroke, like an
  uncalibrated open-loop actuator); creep of 1 % per decade from 0.1 s over three decades
  (Physik Instrumente: ``dL(t) = dL_0.1s (1 + g lg(t / 0.1 s))``, ``g`` = 0.01-0.02;
  linear multi-pole creep models: Croft, Shed and Devasia, J. Dyn. Syst. Meas. Control 123,
  2001).  Other classes scale ``beta`` and ``gamma`` by ``100 um / travel`` (the same loop
  in fractions of the stroke) and keep the creep law.

``flexure-10um``: a closed-loop XY flexure of 10 um travel with capacitive sensors, the
short-range high-resolution scanner of AFM on nanostructures (particles, molecules, DNA at
about 0.5-5 nm/px):

- ``f0_hz = 2000``, ``damping_ratio = 0.05``: a shorter flexure is stiffer; short-travel
  (5-15 um) flexure stages resonate at about 2-5 kHz unloaded, the upper end of the
  0.3-3 kHz flexure range for loaded stages (Devasia et al. 2007; Fleming and Leang, "Design,
  Modeling and Control of Nanopositioning Systems", Springer 2014); 2 kHz with a sample on it.
- travel ``0 .. 10 000 nm``, unipolar as above; ``dac_bits = 20``: LSB 9.5 pm.
- ``sensor_noise_nm = 0.03``: at a given bandwidth a capacitive sensor resolves a roughly
  fixed fraction of its range (the electronics' noise is referred to the full-scale gap
  change, Fleming 2013), so the 100 um class's 0.3 nm (3 ppm of the range) is 0.03 nm here;
  short-range capacitive stages are specified at tens of pm.
- ``height_noise_nm = 0.03``: the low end of the 0.03-0.3 nm AFM noise floor in air, that of
  the small, stiff high-resolution scanners.
- ``z_bandwidth_hz = 2000``: within the 0.5-5 kHz of AFM z loops, higher with a small scanner.

``tube-1um``: a piezo tube STM scanner of about 1 um lateral range, the scanner of STM on
atoms (0.01-0.05 nm/px); a tube giving about 5 um at room temperature scans about 1 um at
liquid-helium temperature, where the piezo coefficient falls to roughly a fifth (C. J. Chen,
"Introduction to Scanning Tunneling Microscopy", 2nd ed., Oxford University Press 2008;
B. Voigtlaender, "Scanning Probe Microscopy", Springer 2015).

- ``f0_hz = 5000``, ``damping_ratio = 0.02`` (Q = 25): tube scanners resonate at about
  1-10 kHz, short STM tubes at the upper half, and are very lightly damped (Devasia et al.
  2007; Moheimani, "Accurate and fast nanopositioning with piezoelectric tube scanners",
  Rev. Sci. Instrum. 79, 071101, 2008).
- travel ``-500 .. +500 nm``: bipolar, the quadrant electrodes are driven +-V about the
  tube's rest position.
- ``dac_bits = 20``: SPM controllers drive the tube through 16-20-bit DACs and a
  high-voltage amplifier whose gain (the "low-voltage" high-resolution range) is matched to
  the scan range; 20 bits over 1 um is a 0.95 pm step (a 16-bit DAC over +-10 V has a 0.3 mV
  step; Voigtlaender 2015 on SPM electronics).
- ``sensor_noise_nm = 0.002`` (2 pm): **the class is open-loop in practice** (STM tubes have
  no position sensor; the position is the command times a sensitivity calibrated on a known
  lattice), so ``open_loop = True``: the position the controller reads is the applied
  (clipped, quantised) command, not a sensor, and ``sensor_noise_nm`` is the drive noise
  referred to position: about 1 mV RMS of high-voltage amplifier noise times the tube's
  2-3 nm/V at low temperature, 2-3 pm.  (The model adds it to the reading instead of
  moving the tip by it; at pm amplitudes the controller sees the same relation between
  reading and tip.)  Atom-resolved STM and atom tracking hold the tip over one atom to a
  few pm (Pohl and Moeller, "'Tracking' tunneling microscopy", Rev. Sci. Instrum. 59, 840,
  1988).
- ``height_noise_nm = 0.002``: the z noise floor of a low-temperature STM is about 1-3 pm RMS
  (Voigtlaender 2015, vibration isolation and noise).
- ``z_bandwidth_hz = 1000``: the tunnelling-current preamplifier at 1e9 V/A has about 1 kHz
  of bandwidth, which limits the z loop (Voigtlaender 2015, current amplifier).
- Hysteresis and creep **off** by default although the tube is open-loop: the calibrated
  sensitivity is measured at the scale of use, which absorbs the small-signal gain the
  Bouc-Wen model has, and at the strokes the class is chosen for (images of at most a fifth
  of the travel, climbs of a few nm) the loop width, which grows with the stroke, is a
  fraction of a percent of the frame; ``hysteresis=True, creep=True`` switches the open-loop
  model on (then the controller, reading the command, does not see them, as on a real tube).

``ideal`` (the plain ``PlantConfig()``, :meth:`PlantConfig.ideal`) is the exact vehicle
of the paper reproductions: ``x = u`` exactly, no quantisation, no noise, no lag, travel
+-100 um.

JSON: :meth:`PlantConfig.to_dict` writes infinite values as the string ``"inf"`` (JSON has
no infinity); :meth:`PlantConfig.from_dict` reads them back.

Vector layouts
--------------
``params`` (length ``N_PARAMS``)::

    0 P_SENSOR_NOISE   sensor noise RMS, nm          1 P_HEIGHT_NOISE  height noise RMS, nm
    2 P_IDEAL          1.0: ideal dynamics (x = m)   3 P_PHI00 .. 6 P_PHI11  Phi, row-major
    7 P_GAM0, 8 P_GAM1 Gamma (input vector)          9 P_TRAVEL_MIN, 10 P_TRAVEL_MAX  nm
    11 P_DAC_LSB       DAC LSB, nm (0 = ideal DAC)   12 P_DAC_MAXCODE  2**bits - 1
    13 P_HYS_ALPHA     14 P_HYS_BETA (1/nm)          15 P_HYS_GAMMA (1/nm)
    16 P_N_CREEP       active creep poles            17 P_CREEP_GAIN  creep per decade
    18 .. 23 P_CREEP_A + k   1 - exp(-dt / tau_k)    24 P_Z_ALPHA  1 - exp(-2 pi f_z dt)
    25 P_DT            control period, s
    26 P_DRIFT_ON      1.0: the sample drifts       27 P_DRIFT_VX, 28 P_DRIFT_VY  nm/s
    29 P_DRIFT_W       drift turn rate, rad/s       30 P_DRIFT_N  profile breakpoints used
    31 .. 31 + 3 * MAX_DRIFT_POINTS - 1  P_DRIFT_PTS + 3 k + (0, 1, 2): t_s, dx_nm, dy_nm
    223 P_OPEN_LOOP    1.0: the position read is the applied command (no sensor)
    224 P_TRAVEL_Y_OFFSET  the y axis's travel minimum minus the x axis's, nm

``state`` (length ``N_STATE``; axis ``a`` = 0 for x, 1 for y)::

    0 S_X, 1 S_Y       actual position, nm
    2 S_VX, 3 S_VY     actual velocity, nm/s
    4 S_UX, 5 S_UY     last applied (clipped, quantised) command, nm
    6 S_HX, 7 S_HY     Bouc-Wen hysteresis state h, nm
    8 .. 13  S_CX + k  creep filter states f_k of x, nm (k < MAX_CREEP_POLES)
    14 .. 19 S_CY + k  creep filter states f_k of y, nm
    20 S_Z             z-feedback output (filtered height), nm
    21 S_Z_READY       1.0 once the z filter has been initialised on the sample
    22 S_TICK          plant steps done; the plant's clock is ``S_TICK * dt_s``
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit
from scipy.linalg import expm

from spm_scan.base.compiled import NO_REFCOUNTS
from spm_scan.base.errors import ConfigError, check_finite, check_positive
from spm_scan.base.serial import parse_json
from spm_scan.sample.surface import KIND_FLAT, surface_point

if TYPE_CHECKING:
    from spm_scan.sample.topography import Topography

log = logging.getLogger(__name__)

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

#: standard normal draws consumed per tick: x sensor, y sensor, height
N_NOISE = 3

#: most creep poles per axis (decades of creep time constants)
MAX_CREEP_POLES = 6

#: most breakpoints of a piecewise-linear drift profile
MAX_DRIFT_POINTS = 64

# parameter vector layout
P_SENSOR_NOISE = 0
P_HEIGHT_NOISE = 1
P_IDEAL = 2
P_PHI00 = 3
P_PHI01 = 4
P_PHI10 = 5
P_PHI11 = 6
P_GAM0 = 7
P_GAM1 = 8
P_TRAVEL_MIN = 9
P_TRAVEL_MAX = 10
P_DAC_LSB = 11
P_DAC_MAXCODE = 12
P_HYS_ALPHA = 13
P_HYS_BETA = 14
P_HYS_GAMMA = 15
P_N_CREEP = 16
P_CREEP_GAIN = 17
P_CREEP_A = 18
P_Z_ALPHA = P_CREEP_A + MAX_CREEP_POLES
P_DT = P_Z_ALPHA + 1
# sample drift (fixed length for every config: the batch engine stacks parameter vectors)
P_DRIFT_ON = P_DT + 1  # 1.0 when any drift is configured
P_DRIFT_VX = P_DRIFT_ON + 1  # initial drift velocity, nm/s
P_DRIFT_VY = P_DRIFT_VX + 1
P_DRIFT_W = P_DRIFT_VY + 1  # turn rate of the drift velocity, rad/s
P_DRIFT_N = P_DRIFT_W + 1  # breakpoints of the displacement profile in use
P_DRIFT_PTS = P_DRIFT_N + 1  # (t_s, dx_nm, dy_nm) per breakpoint, MAX_DRIFT_POINTS of them
P_OPEN_LOOP = P_DRIFT_PTS + 3 * MAX_DRIFT_POINTS  # 1.0: read the command, not a sensor
P_TRAVEL_Y_OFFSET = P_OPEN_LOOP + 1  # y travel window = x window + this, nm
N_PARAMS = P_TRAVEL_Y_OFFSET + 1

# state vector layout (x at index i, y at index i + 1 for the per-axis pairs)
S_X = 0  # actual position, nm
S_Y = 1
S_VX = 2  # actual velocity, nm/s
S_VY = 3
S_UX = 4  # last applied command, nm
S_UY = 5
S_HX = 6  # hysteresis state, nm
S_HY = 7
S_CX = 8  # creep filter states of x, nm
S_CY = S_CX + MAX_CREEP_POLES
S_Z = S_CY + MAX_CREEP_POLES  # filtered height, nm
S_Z_READY = S_Z + 1
S_TICK = S_Z_READY + 1  # plant steps done (plant time = S_TICK * P_DT, the sample's drift clock)
N_STATE = S_TICK + 1

_INF_FIELDS = ("f0_hz", "z_bandwidth_hz")


def _check_rate(name: str, value: float, *, allow_zero: bool) -> float:
    """A frequency that may be ``inf`` (and, if allowed, 0): both mean "ideal"."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number, got {value!r}") from None
    if v == math.inf:
        return v
    bound = ">= 0" if allow_zero else "> 0"
    if math.isnan(v) or v < 0 or (v == 0 and not allow_zero):
        raise ConfigError(f"{name}: expected a number {bound} or inf, got {value!r}")
    return v


def _check_int(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ConfigError(f"{name}: expected an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= int(value) <= hi:
        raise ConfigError(f"{name}: expected an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


@dataclass(frozen=True, kw_only=True)
class PlantConfig:
    """Physical parameters of the simulated stage (both axes alike) and probe.

    The default is the ideal stage (:meth:`ideal`); :meth:`realistic` gives documented values
    for a closed-loop 100 um flexure stage (see the module docstring for sources).

    Attributes
    ----------
    f0_hz : float
        First resonance of each axis, Hz; ``inf`` or 0 is the ideal stage (``x = u``).
    damping_ratio : float
        Damping ratio zeta of the resonance (> 0; >= 1 is overdamped); unused when ideal.
    travel_min_nm, travel_max_nm : float
        Travel of each axis, nm; commands are clipped to it.
    travel_y_nm : (float, float) or None
        The y axis's own travel ``(min, max)``, nm, as wide as the x axis's; None (default):
        the x axis's (:func:`~instruments.factory.fit_travel` sets it when needed).
    dac_bits : int
        Resolution of the DAC spanning the travel; 0 = no quantisation.
    sensor_noise_nm : float
        RMS noise of the position sensors per sample, nm.
    height_noise_nm : float
        RMS noise of the height reading per sample, nm.
    z_bandwidth_hz : float
        -3 dB bandwidth of the first-order z-feedback lag, Hz; ``inf`` = no lag.
    hysteresis_alpha : float
        Bouc-Wen ``alpha`` (dimensionless, in [0, 1)); 0 = no hysteresis.
    hysteresis_beta_per_nm, hysteresis_gamma_per_nm : float
        Bouc-Wen ``beta`` (> 0 when hysteresis is on) and ``gamma`` (``-beta < gamma <=
        beta``), 1/nm.  The saturated loop half-height is ``alpha / (beta + gamma)`` nm.
    creep_per_decade : float
        Creep, fraction of a step per decade of time (in [0, 1 / creep_decades)); 0 = none.
    creep_tau_min_s : float
        Time constant of the fastest creep pole, s.
    creep_decades : int
        Number of decade-spaced creep poles, 1 .. ``MAX_CREEP_POLES`` (1 = one slow pole).
    drift_nm_s : (float, float)
        Initial drift velocity of the sample, nm/s (0, 0: none).
    drift_turn_rad_s : float
        Turn rate of the drift velocity, rad/s (constant speed, rotating direction).
    drift_profile : tuple of (t_s, dx_nm, dy_nm)
        Measured drift displacement breakpoints, at most ``MAX_DRIFT_POINTS``, times >= 0
        strictly increasing; added to the velocity part.
    open_loop : bool
        No position sensor (an STM tube): the position read is the applied command plus
        ``sensor_noise_nm`` (then the drive noise referred to position), not the stage's.
    scanner : str
        Name of the scanner class the configuration was built from (:data:`SCANNER_CLASSES`,
        ``ideal``; empty: built field by field).  A label for the record: it takes no part in
        the physics or in equality, and fields changed afterwards (noise, drift, the travel
        window moved by :func:`~instruments.factory.fit_travel`) are recorded as they are.
    """

    f0_hz: float = math.inf
    damping_ratio: float = 0.05
    travel_min_nm: float = -100_000.0
    travel_max_nm: float = 100_000.0
    dac_bits: int = 0
    sensor_noise_nm: float = 0.0
    height_noise_nm: float = 0.0
    z_bandwidth_hz: float = math.inf
    hysteresis_alpha: float = 0.0
    hysteresis_beta_per_nm: float = 0.0
    hysteresis_gamma_per_nm: float = 0.0
    creep_per_decade: float = 0.0
    creep_tau_min_s: float = 0.1
    creep_decades: int = 3
    drift_nm_s: tuple[float, float] = (0.0, 0.0)
    drift_turn_rad_s: float = 0.0
    drift_profile: tuple[tuple[float, float, float], ...] = ()
    open_loop: bool = False
    travel_y_nm: tuple[float, float] | None = None
    scanner: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "f0_hz", _check_rate("f0_hz", self.f0_hz, allow_zero=True))
        set_(self, "damping_ratio", check_positive("damping_ratio", self.damping_ratio))
        tmin = check_finite("travel_min_nm", self.travel_min_nm)
        tmax = check_finite("travel_max_nm", self.travel_max_nm)
        if not tmax > tmin:
            raise ConfigError(
                f"travel_max_nm: expected a value > travel_min_nm = {tmin!r}, "
                f"got {self.travel_max_nm!r}"
            )
        set_(self, "travel_min_nm", tmin)
        set_(self, "travel_max_nm", tmax)
        set_(self, "dac_bits", _check_int("dac_bits", self.dac_bits, 0, 48))
        for name in ("sensor_noise_nm", "height_noise_nm"):
            set_(self, name, check_positive(name, getattr(self, name), allow_zero=True))
        set_(
            self,
            "z_bandwidth_hz",
            _check_rate("z_bandwidth_hz", self.z_bandwidth_hz, allow_zero=False),
        )
        alpha = check_positive("hysteresis_alpha", self.hysteresis_alpha, allow_zero=True)
        if alpha >= 1.0:
            raise ConfigError(f"hysteresis_alpha: expected a number in [0, 1), got {alpha!r}")
        beta = check_positive(
            "hysteresis_beta_per_nm", self.hysteresis_beta_per_nm, allow_zero=True
        )
        gamma = check_finite("hysteresis_gamma_per_nm", self.hysteresis_gamma_per_nm)
        if alpha > 0.0:
            if beta <= 0.0:
                raise ConfigError(
                    f"hysteresis_beta_per_nm: expected a number > 0 when hysteresis_alpha > 0, "
                    f"got {self.hysteresis_beta_per_nm!r}"
                )
            if not -beta < gamma <= beta:
                raise ConfigError(
                    f"hysteresis_gamma_per_nm: expected -beta < gamma <= beta "
                    f"(beta = {beta!r}), got {self.hysteresis_gamma_per_nm!r}"
                )
        set_(self, "hysteresis_alpha", alpha)
        set_(self, "hysteresis_beta_per_nm", beta)
        set_(self, "hysteresis_gamma_per_nm", gamma)
        decades = _check_int("creep_decades", self.creep_decades, 1, MAX_CREEP_POLES)
        set_(self, "creep_decades", decades)
        g = check_positive("creep_per_decade", self.creep_per_decade, allow_zero=True)
        if g * decades >= 1.0:
            raise ConfigError(
                f"creep_per_decade: expected a number in [0, 1/creep_decades = {1.0 / decades:g}), "
                f"got {self.creep_per_decade!r}"
            )
        set_(self, "creep_per_decade", g)
        set_(self, "creep_tau_min_s", check_positive("creep_tau_min_s", self.creep_tau_min_s))
        set_(self, "drift_nm_s", _check_drift_velocity(self.drift_nm_s))
        set_(self, "drift_turn_rad_s", check_finite("drift_turn_rad_s", self.drift_turn_rad_s))
        set_(self, "drift_profile", _check_drift_profile(self.drift_profile))
        set_(self, "travel_y_nm", _check_y_travel(self.travel_y_nm, tmax - tmin))
        if not isinstance(self.open_loop, bool | np.bool_):
            raise ConfigError(f"open_loop: expected True or False, got {self.open_loop!r}")
        set_(self, "open_loop", bool(self.open_loop))
        if not isinstance(self.scanner, str):
            raise ConfigError(f"scanner: expected a scanner class name, got {self.scanner!r}")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def ideal(cls) -> PlantConfig:
        """The ideal stage: ``x = u`` exactly, no quantisation, no noise, no z lag."""
        return cls(scanner="ideal")

    @classmethod
    def realistic(cls, *, hysteresis: bool = False, creep: bool = False) -> PlantConfig:
        """The ``flexure-100um`` class: a closed-loop 100 um XY flexure stage with capacitive
        sensors under an AFM probe.

        Parameters
        ----------
        hysteresis : bool
            Add open-loop Bouc-Wen hysteresis (about 11 % loop width over a full sweep).
        creep : bool
            Add open-loop creep (1 % of a step per decade, from 0.1 s over three decades).

        Returns
        -------
        PlantConfig
            The values documented (with sources) in the module docstring.
        """
        return scanner_class("flexure-100um").plant(hysteresis=hysteresis, creep=creep)

    @classmethod
    def named(cls, name: str, *, hysteresis: bool = False, creep: bool = False) -> PlantConfig:
        """The plant of a scanner class by name (``realistic`` = ``flexure-100um``, ``ideal``).

        ``auto`` needs the sample: :meth:`for_sample` or :func:`scanner_for`.
        """
        if isinstance(name, str) and name.strip().lower() == "auto":
            raise ConfigError(
                "plant: 'auto' picks the scanner for a sample: use PlantConfig.for_sample(size_nm) "
                "or scanner_for(topography)"
            )
        return scanner_class(name).plant(hysteresis=hysteresis, creep=creep)

    @classmethod
    def for_sample(cls, size_nm: float, pixel_size_nm: float | None = None) -> PlantConfig:
        """The ``auto`` choice: the plant of the smallest scanner class whose travel covers an
        image ``size_nm`` wide with margin (:func:`choose_scanner`)."""
        return choose_scanner(size_nm, pixel_size_nm).plant()

    # ------------------------------------------------------------------ properties
    @property
    def is_ideal_dynamics(self) -> bool:
        """True when the axes have no resonance (``f0_hz`` is inf or 0)."""
        return self.f0_hz == 0.0 or math.isinf(self.f0_hz)

    @property
    def drifts(self) -> bool:
        """True when the sample is displaced at some time (a drift velocity or a profile)."""
        return self.drift_nm_s != (0.0, 0.0) or any(
            (dx, dy) != (0.0, 0.0) for _, dx, dy in self.drift_profile
        )

    @property
    def y_travel_nm(self) -> tuple[float, float]:
        """The y axis's travel ``(min, max)``, nm (:attr:`travel_y_nm`, else the x axis's)."""
        if self.travel_y_nm is None:
            return self.travel_min_nm, self.travel_max_nm
        return self.travel_y_nm

    @property
    def dac_lsb_nm(self) -> float:
        """DAC step, nm: ``(travel_max - travel_min) / 2**dac_bits``; 0 without quantisation."""
        if self.dac_bits == 0:
            return 0.0
        return (self.travel_max_nm - self.travel_min_nm) / 2.0**self.dac_bits

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict of the fields; infinite values become the string ``"inf"``."""
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float) and math.isinf(v):
                d[k] = "inf" if v > 0 else "-inf"
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PlantConfig:
        """Inverse of :meth:`to_dict` (accepts ``"inf"`` strings); unknown keys are an error."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(
                f"plant: expected fields among {sorted(names)}, got unknown {unknown}"
            )
        kw: dict[str, Any] = {
            k: float(v) if isinstance(v, str) and v in ("inf", "-inf") else v for k, v in d.items()
        }
        return cls(**kw)


# --------------------------------------------------------------------------------------
# scanner classes
# --------------------------------------------------------------------------------------
#: the ``auto`` choice leaves this fraction of the travel at most to the image (module docstring)
AUTO_MAX_FILL = 0.2

#: open-loop Bouc-Wen values of the 100 um class; other classes scale beta, gamma by travel
_HYSTERESIS_100UM = {"alpha": 0.3, "beta_per_nm": 2e-5, "gamma_per_nm": 2e-5}
_TRAVEL_100UM_NM = 100_000.0
#: open-loop creep: 1 % per decade from 0.1 s over three decades (every class)
_CREEP = {"creep_per_decade": 0.01, "creep_tau_min_s": 0.1, "creep_decades": 3}

#: a chosen class should resolve the image's pixel: DAC step and position noise below these
_MAX_LSB_PX = 0.125
_MAX_NOISE_PX = 0.5


@dataclass(frozen=True, kw_only=True)
class ScannerClass:
    """A documented scanner class, as a user picks a scanner for the job.

    Attributes
    ----------
    name : str
        ``--plant`` name (``flexure-100um``, ``flexure-10um``, ``tube-1um``, ``ideal``).
    summary : str
        What the instrument is.
    use : str
        What it is picked for.
    closed_loop : bool
        Position sensors in a servo loop (hysteresis and creep removed); False: open-loop.
    values : dict
        The :class:`PlantConfig` fields of the class (the rest are the ideal defaults).
    sources : tuple of str
        Where the numbers come from (the module docstring gives them per parameter).
    """

    name: str
    summary: str
    use: str
    closed_loop: bool
    values: dict[str, Any]
    sources: tuple[str, ...]

    @property
    def travel_nm(self) -> float:
        """Travel of each axis, nm (the ideal stage's +-100 um for ``ideal``)."""
        c = PlantConfig(**self.values)
        return c.travel_max_nm - c.travel_min_nm

    @property
    def is_ideal(self) -> bool:
        return self.name == "ideal"

    def plant(self, *, hysteresis: bool = False, creep: bool = False) -> PlantConfig:
        """The class's :class:`PlantConfig`, named after it.

        Parameters
        ----------
        hysteresis, creep : bool
            Add the open-loop Bouc-Wen hysteresis (``beta``, ``gamma`` scaled to the travel:
            the same loop in fractions of the stroke as the 100 um class's) and the open-loop
            creep law (module docstring).  Not for ``ideal``.
        """
        extra: dict[str, Any] = {}
        if (hysteresis or creep) and self.is_ideal:
            raise ConfigError("plant ideal: the ideal stage has no hysteresis or creep")
        if hysteresis:
            scale = _TRAVEL_100UM_NM / self.travel_nm
            extra |= {
                "hysteresis_alpha": _HYSTERESIS_100UM["alpha"],
                "hysteresis_beta_per_nm": _HYSTERESIS_100UM["beta_per_nm"] * scale,
                "hysteresis_gamma_per_nm": _HYSTERESIS_100UM["gamma_per_nm"] * scale,
            }
        if creep:
            extra |= _CREEP
        return PlantConfig(**self.values, **extra, scanner=self.name)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description: name, use, loop, every parameter, sources."""
        return {
            "name": self.name,
            "summary": self.summary,
            "use": self.use,
            "closed_loop": self.closed_loop,
            "travel_nm": self.travel_nm,
            "dac_lsb_nm": self.plant().dac_lsb_nm,
            "plant": self.plant().to_dict(),
            "sources": list(self.sources),
        }


_DEVASIA = (
    "Devasia, Eleftheriou, Moheimani, A survey of control issues in nanopositioning, "
    "IEEE Trans. Control Syst. Technol. 15(5), 2007"
)
_FLEMING = (
    "Fleming, A review of nanometer resolution position sensors: operation and performance, "
    "Sens. Actuators A 190, 2013"
)
_FLEMING_LEANG = (
    "Fleming, Leang, Design, Modeling and Control of Nanopositioning Systems, Springer 2014"
)
_PI = "Physik Instrumente, Piezoelectrics in Positioning (tutorial): open-loop hysteresis, creep"
_CHEN = "Chen, Introduction to Scanning Tunneling Microscopy, 2nd ed., Oxford University Press 2008"
_VOIGTLAENDER = "Voigtlaender, Scanning Probe Microscopy, Springer 2015"
_MOHEIMANI = (
    "Moheimani, Accurate and fast nanopositioning with piezoelectric tube scanners, "
    "Rev. Sci. Instrum. 79, 071101, 2008"
)
_POHL = "Pohl, Moeller, 'Tracking' tunneling microscopy, Rev. Sci. Instrum. 59, 840, 1988"

#: the documented scanner classes, smallest travel first, then ``ideal`` (module docstring)
SCANNER_CLASSES: dict[str, ScannerClass] = {
    c.name: c
    for c in (
        ScannerClass(
            name="tube-1um",
            summary="piezo tube STM scanner, about 1 um range (low temperature), open-loop",
            use="STM of atoms and molecules, 0.01-0.05 nm/px",
            closed_loop=False,
            values={
                "f0_hz": 5000.0,
                "damping_ratio": 0.02,
                "travel_min_nm": -500.0,
                "travel_max_nm": 500.0,
                "dac_bits": 20,
                "sensor_noise_nm": 0.002,
                "height_noise_nm": 0.002,
                "z_bandwidth_hz": 1000.0,
                "open_loop": True,
            },
            sources=(_DEVASIA, _MOHEIMANI, _CHEN, _VOIGTLAENDER, _POHL),
        ),
        ScannerClass(
            name="flexure-10um",
            summary="closed-loop XY flexure, 10 um travel, capacitive sensors",
            use="AFM of nanostructures (particles, molecules, DNA), 0.5-5 nm/px",
            closed_loop=True,
            values={
                "f0_hz": 2000.0,
                "damping_ratio": 0.05,
                "travel_min_nm": 0.0,
                "travel_max_nm": 10_000.0,
                "dac_bits": 20,
                "sensor_noise_nm": 0.03,
                "height_noise_nm": 0.03,
                "z_bandwidth_hz": 2000.0,
            },
            sources=(_DEVASIA, _FLEMING, _FLEMING_LEANG, _PI),
        ),
        ScannerClass(
            name="flexure-100um",
            summary="closed-loop XY flexure, 100 um travel, capacitive sensors",
            use="AFM overviews and large features, 5-400 nm/px",
            closed_loop=True,
            values={
                "f0_hz": 1000.0,
                "damping_ratio": 0.05,
                "travel_min_nm": 0.0,
                "travel_max_nm": 100_000.0,
                "dac_bits": 20,
                "sensor_noise_nm": 0.3,
                "height_noise_nm": 0.1,
                "z_bandwidth_hz": 1000.0,
            },
            sources=(_DEVASIA, _FLEMING, _PI),
        ),
        ScannerClass(
            name="ideal",
            summary="the paper's exact vehicle: x = u, no quantisation, noise or lag",
            use="reproductions of the paper, controller studies without instrument effects",
            closed_loop=True,
            values={},
            sources=("the paper's simulations (exact kinematics)",),
        ),
    )
}

#: other names ``--plant`` accepts for a class
SCANNER_ALIASES = {"realistic": "flexure-100um"}

#: every ``--plant`` value: ``auto``, the aliases, the classes
PLANT_CHOICES = (
    "auto",
    *SCANNER_ALIASES,
    "ideal",
    *(n for n in reversed(SCANNER_CLASSES) if n != "ideal"),
)


def scanner_class(name: str) -> ScannerClass:
    """The scanner class called ``name`` (an alias such as ``realistic`` included).

    Raises
    ------
    ConfigError
        An unknown name (one line naming the choices); ``auto`` (it needs the sample).
    """
    if not isinstance(name, str):
        raise ConfigError(f"plant: expected a scanner class name, got {name!r}")
    key = name.strip().lower()
    key = SCANNER_ALIASES.get(key, key)
    if key not in SCANNER_CLASSES:
        if key == "auto":
            raise ConfigError("plant: 'auto' needs the sample (choose_scanner, scanner_for)")
        raise ConfigError(
            f"plant: unknown scanner class {name!r}; expected one of {', '.join(PLANT_CHOICES)}"
        )
    return SCANNER_CLASSES[key]


def choose_scanner(size_nm: float, pixel_size_nm: float | None = None) -> ScannerClass:
    """The ``auto`` rule: the smallest class whose travel covers an image ``size_nm`` wide
    (its larger side) with margin, as a user picks a scanner for the job.

    With margin: ``size_nm <= AUTO_MAX_FILL * travel``.  When no class covers the image
    with margin, the smallest that covers it at all; wider than every travel is an error.
    With ``pixel_size_nm``, a class whose DAC step or position noise does not resolve the
    pixel is reported (a warning: the image is too fine for its width on every class).
    """
    size = check_positive("size_nm", size_nm)
    ranked = sorted((c for c in SCANNER_CLASSES.values() if not c.is_ideal), key=_travel)
    chosen = next((c for c in ranked if size <= AUTO_MAX_FILL * c.travel_nm), None)
    if chosen is None:
        chosen = next((c for c in ranked if size <= c.travel_nm), None)
        if chosen is None:
            big = ranked[-1]
            raise ConfigError(
                f"plant auto: the sample spans {size:.6g} nm, more than the largest scanner "
                f"class ({big.name}, {big.travel_nm:.6g} nm of travel); use --plant ideal"
            )
        log.info(
            "plant auto: %s (the %.6g nm sample fills %.0f %% of its travel)",
            chosen.name,
            size,
            100.0 * size / chosen.travel_nm,
        )
    if pixel_size_nm is not None:
        px = check_positive("pixel_size_nm", pixel_size_nm)
        p = chosen.plant()
        if p.dac_lsb_nm > _MAX_LSB_PX * px or p.sensor_noise_nm > _MAX_NOISE_PX * px:
            log.warning(
                "plant auto: %s (the smallest travel for a %.6g nm image) has a %.3g nm DAC "
                "step and %.3g nm position noise, coarse for %.3g nm pixels",
                chosen.name,
                size,
                p.dac_lsb_nm,
                p.sensor_noise_nm,
                px,
            )
    return chosen


def _travel(c: ScannerClass) -> float:
    return c.travel_nm


def scanner_for(sample: Topography) -> PlantConfig:
    """The ``auto`` plant of a sample: :func:`choose_scanner` on its larger side and pixel."""
    w, h = sample.size_nm
    return choose_scanner(max(w, h), sample.pixel_size_nm).plant()


def _check_y_travel(value: Any, width: float) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ConfigError(
            f"travel_y_nm: expected (min, max) in nm or None, got {value!r}"
        ) from None
    lo = check_finite("travel_y_nm[0]", lo)
    hi = check_finite("travel_y_nm[1]", hi)
    if not math.isclose(hi - lo, width, rel_tol=1e-9, abs_tol=1e-9):
        raise ConfigError(
            f"travel_y_nm: expected a window as wide as the x travel ({width:.6g} nm), "
            f"got {value!r}"
        )
    return lo, hi


def _check_drift_velocity(value: Any) -> tuple[float, float]:
    try:
        vx, vy = value
    except (TypeError, ValueError):
        raise ConfigError(f"drift_nm_s: expected (vx, vy) in nm/s, got {value!r}") from None
    return check_finite("drift_nm_s[0]", vx), check_finite("drift_nm_s[1]", vy)


def _check_drift_profile(value: Any) -> tuple[tuple[float, float, float], ...]:
    """Breakpoints ``(t_s, dx_nm, dy_nm)`` as a tuple of float triples, validated."""
    try:
        rows = [tuple(r) for r in value]
    except TypeError:
        raise ConfigError(
            f"drift_profile: expected a sequence of (t_s, dx_nm, dy_nm), got {value!r}"
        ) from None
    if len(rows) > MAX_DRIFT_POINTS:
        raise ConfigError(
            f"drift_profile: expected at most {MAX_DRIFT_POINTS} breakpoints, got {len(rows)}"
        )
    out: list[tuple[float, float, float]] = []
    for k, r in enumerate(rows):
        if len(r) != 3:
            raise ConfigError(f"drift_profile[{k}]: expected (t_s, dx_nm, dy_nm), got {r!r}")
        t, dx, dy = (check_finite(f"drift_profile[{k}]", v) for v in r)
        if t < 0 or (out and not t > out[-1][0]):
            prev = f" > {out[-1][0]!r}" if out else " >= 0"
            raise ConfigError(
                f"drift_profile[{k}]: expected a time{prev} (times >= 0, strictly increasing), got {t!r}"
            )
        out.append((t, dx, dy))
    return tuple(out)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


_MAX_PROFILE_BYTES = 1 << 20
"""Largest drift-profile file read (MAX_DRIFT_POINTS breakpoints take a few KiB)."""


def load_drift_profile(path: str | Path) -> tuple[tuple[float, float, float], ...]:
    """Read drift breakpoints ``(t_s, dx_nm, dy_nm)`` from a CSV or JSON file.

    CSV: three columns per line, comma-separated, optional header line (``t_s,dx_nm,dy_nm``),
    ``#`` comments.  JSON: ``{"t_s": [...], "dx_nm": [...], "dy_nm": [...]}`` or a list of
    triples.  Errors name the file and the line or key.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:  # bounded: /dev/zero or a huge file is refused, not read
            raw = fh.read(_MAX_PROFILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"drift profile {p}: cannot read ({exc.strerror or exc})") from None
    if len(raw) > _MAX_PROFILE_BYTES:
        raise ConfigError(
            f"drift profile {p}: larger than {_MAX_PROFILE_BYTES >> 20} MiB; expected at most "
            f"{MAX_DRIFT_POINTS} breakpoints as CSV or JSON"
        )
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"drift profile {p}: not a text file (byte {exc.start} is not UTF-8); "
            "expected CSV or JSON"
        ) from None
    rows: list[Any]
    if p.suffix.lower() == ".json":
        obj = parse_json(text, what=f"drift profile {p}")
        if isinstance(obj, dict):
            try:
                cols = [list(obj[k]) for k in ("t_s", "dx_nm", "dy_nm")]
            except (KeyError, TypeError) as exc:
                raise ConfigError(
                    f"drift profile {p}: expected keys t_s, dx_nm, dy_nm (lists), missing or bad {exc}"
                ) from None
            if len({len(c) for c in cols}) != 1:
                raise ConfigError(
                    f"drift profile {p}: expected t_s, dx_nm, dy_nm of equal length, "
                    f"got {[len(c) for c in cols]}"
                )
            rows = list(zip(*cols, strict=True))
        elif isinstance(obj, list):
            rows = obj
        else:
            raise ConfigError(
                f"drift profile {p}: expected an object or a list, got {type(obj).__name__}"
            )
    else:
        rows = []
        header = False
        for n, line in enumerate(text.splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            parts = [v.strip() for v in line.replace(";", ",").split(",")]
            try:
                if len(parts) != 3:
                    raise ValueError
                rows.append(tuple(float(v) for v in parts))
            except ValueError:
                if not rows and not header and not all(map(_is_number, parts)):  # the header
                    header = True
                    continue
                raise ConfigError(
                    f"drift profile {p}, line {n}: expected three numbers t_s, dx_nm, dy_nm, got {line!r}"
                ) from None
    if not rows:
        raise ConfigError(f"drift profile {p}: expected at least one breakpoint, got none")
    try:
        return _check_drift_profile(rows)
    except ConfigError as exc:
        raise ConfigError(f"drift profile {p}: {exc}") from None


def drift_max_speed_nm_s(config: PlantConfig) -> float:
    """Upper bound of the sample's drift speed, nm/s: ``|v0|`` plus the profile's fastest segment."""
    v = math.hypot(*config.drift_nm_s)
    prof = config.drift_profile
    fastest = 0.0
    for (t0, x0, y0), (t1, x1, y1) in itertools.pairwise(prof):
        fastest = max(fastest, math.hypot(x1 - x0, y1 - y0) / (t1 - t0))
    return v + fastest


def _drift_params(config: PlantConfig, p: np.ndarray) -> None:
    """Fill the drift slots of a parameter vector (all zero: no drift)."""
    if not config.drifts:
        return
    p[P_DRIFT_ON] = 1.0
    p[P_DRIFT_VX], p[P_DRIFT_VY] = config.drift_nm_s
    p[P_DRIFT_W] = config.drift_turn_rad_s
    p[P_DRIFT_N] = len(config.drift_profile)
    for k, triple in enumerate(config.drift_profile):
        p[P_DRIFT_PTS + 3 * k : P_DRIFT_PTS + 3 * k + 3] = triple


def drift_displacement_nm(config: PlantConfig, t_s: Any) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth sample displacement ``(dx_nm, dy_nm)`` at times ``t_s`` (evaluation only).

    The very function the compiled plant evaluates (:func:`_drift_at`), so truth and
    simulation cannot disagree.
    """
    t = np.asarray(t_s, dtype=float)
    p = np.zeros(N_PARAMS)
    _drift_params(config, p)
    flat = np.ascontiguousarray(t.ravel())
    dx, dy = _drift_many(p, flat)
    return dx.reshape(t.shape), dy.reshape(t.shape)


# --------------------------------------------------------------------------------------
# arrays
# --------------------------------------------------------------------------------------
def _discretise(f0_hz: float, zeta: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation ``(Phi (2, 2), Gamma (2,))`` of the resonance."""
    w0 = 2.0 * math.pi * f0_hz
    m = np.zeros((3, 3))
    m[0, 1] = 1.0
    m[1, 0] = -w0 * w0
    m[1, 1] = -2.0 * zeta * w0
    m[1, 2] = w0 * w0
    e = expm(m * dt_s)
    return e[:2, :2].copy(), e[:2, 2].copy()


def plant_arrays(
    config: PlantConfig, dt_s: float, x0_nm: float, y0_nm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Parameter and initial-state vectors of the plant at control period ``dt_s``.

    Parameters
    ----------
    config : PlantConfig
        The physics.
    dt_s : float
        Control period, s.
    x0_nm, y0_nm : float
        Initial set-point, nm.  The stage starts at rest at the equilibrium for that command
        (clipped to the travel and quantised): hysteresis and creep states relaxed, the z
        filter waiting for its first on-sample reading.

    Returns
    -------
    params : ndarray, shape (N_PARAMS,)
    state : ndarray, shape (N_STATE,)
        Layouts in the module docstring.
    """
    dt_s = check_positive("dt_s", dt_s)
    x0_nm = check_finite("x0_nm", x0_nm)
    y0_nm = check_finite("y0_nm", y0_nm)
    c = config
    p = np.zeros(N_PARAMS)
    p[P_SENSOR_NOISE] = c.sensor_noise_nm
    p[P_HEIGHT_NOISE] = c.height_noise_nm
    if c.is_ideal_dynamics:
        p[P_IDEAL] = 1.0
        phi, gam = np.eye(2), np.zeros(2)
    else:
        phi, gam = _discretise(c.f0_hz, c.damping_ratio, dt_s)
    p[P_PHI00], p[P_PHI01], p[P_PHI10], p[P_PHI11] = phi.ravel()
    p[P_GAM0], p[P_GAM1] = gam
    p[P_TRAVEL_MIN] = c.travel_min_nm
    p[P_TRAVEL_MAX] = c.travel_max_nm
    p[P_DAC_LSB] = c.dac_lsb_nm
    p[P_DAC_MAXCODE] = 2.0**c.dac_bits - 1.0 if c.dac_bits else 0.0
    p[P_HYS_ALPHA] = c.hysteresis_alpha
    p[P_HYS_BETA] = c.hysteresis_beta_per_nm
    p[P_HYS_GAMMA] = c.hysteresis_gamma_per_nm
    if c.creep_per_decade > 0.0:
        p[P_N_CREEP] = c.creep_decades
        p[P_CREEP_GAIN] = c.creep_per_decade
        for k in range(c.creep_decades):
            p[P_CREEP_A + k] = -math.expm1(-dt_s / (c.creep_tau_min_s * 10.0**k))
    if math.isinf(c.z_bandwidth_hz):
        p[P_Z_ALPHA] = 1.0
    else:
        p[P_Z_ALPHA] = -math.expm1(-2.0 * math.pi * c.z_bandwidth_hz * dt_s)
    p[P_DT] = dt_s
    _drift_params(c, p)
    p[P_OPEN_LOOP] = 1.0 if c.open_loop else 0.0
    p[P_TRAVEL_Y_OFFSET] = c.y_travel_nm[0] - c.travel_min_nm

    s = np.zeros(N_STATE)
    for a, u0 in enumerate((x0_nm, y0_nm)):
        shift = p[P_TRAVEL_Y_OFFSET] if a == 1 else 0.0
        tmin, tmax = p[P_TRAVEL_MIN] + shift, p[P_TRAVEL_MAX] + shift
        u = _command(u0, u0, tmin, tmax, p[P_DAC_LSB], p[P_DAC_MAXCODE])
        s[S_X + a] = u
        s[S_UX + a] = u
        base = S_CX + a * MAX_CREEP_POLES
        s[base : base + MAX_CREEP_POLES] = u
    return p, s


# --------------------------------------------------------------------------------------
# compiled physics
# --------------------------------------------------------------------------------------
@njit(cache=True, **NO_REFCOUNTS)  # arrays are the caller's
def _command(
    u: float, u_prev: float, tmin: float, tmax: float, lsb: float, maxcode: float
) -> float:
    """The command the DAC outputs for set-point ``u``: clipped, quantised; NaN holds."""
    if u != u:  # NaN: no valid set-point, the DAC keeps its output
        return u_prev
    c = min(max(u, tmin), tmax)
    if lsb > 0.0:
        code: float = math.floor((c - tmin) / lsb + 0.5)
        code = min(max(code, 0.0), maxcode)
        c = tmin + code * lsb
    return c


@njit(cache=True)
def _bw_branch(h: float, a: float, k: float, p: float) -> float:
    """Solution of ``dh/dp = a - k h`` after ``p`` (``k >= 0``)."""
    if k > 0.0:
        g = -math.expm1(-k * p) / k
    else:
        g = p
    return h + (a - k * h) * g


@njit(cache=True)
def _bouc_wen(h: float, du: float, alpha: float, beta: float, gamma: float) -> float:
    """Exact Bouc-Wen (n = 1) update of ``h`` for a monotonic input change ``du``.

    Along the path, with ``s = sign(du)`` and ``p = |du|``: ``dh/dp = s alpha - k h`` with
    ``k = beta + s sign(h) gamma``; linear on each side of ``h = 0``, so it is solved in closed
    form, crossing zero at most once.  Requires ``alpha > 0``, ``beta > 0``, ``|gamma| <= beta``.
    """
    if du == 0.0:
        return h
    s = 1.0 if du > 0.0 else -1.0
    p = abs(du)
    a = s * alpha
    if h * s < 0.0:
        # h opposes the motion: branch sign(h) = -s, decays toward a / k of sign s
        k = beta - gamma
        if k > 0.0:
            p0 = math.log1p(-h * k / a) / k
        else:
            p0 = -h / a
        if p <= p0:
            return _bw_branch(h, a, k, p)
        h = 0.0
        p -= p0
    return _bw_branch(h, a, beta + gamma, p)


@njit(cache=True, **NO_REFCOUNTS)  # arrays are the caller's
def _axis_step(state: np.ndarray, params: np.ndarray, a: int, u_set: float) -> None:
    """Advance axis ``a`` (0 = x, 1 = y) by one control period under set-point ``u_set``."""
    shift = params[P_TRAVEL_Y_OFFSET] if a == 1 else 0.0
    u = _command(
        u_set,
        state[S_UX + a],
        params[P_TRAVEL_MIN] + shift,
        params[P_TRAVEL_MAX] + shift,
        params[P_DAC_LSB],
        params[P_DAC_MAXCODE],
    )
    du = u - state[S_UX + a]
    state[S_UX + a] = u
    alpha = params[P_HYS_ALPHA]
    if alpha > 0.0:
        state[S_HX + a] = _bouc_wen(
            state[S_HX + a], du, alpha, params[P_HYS_BETA], params[P_HYS_GAMMA]
        )
    w = u - state[S_HX + a]
    m = w
    n = int(params[P_N_CREEP])
    if n > 0:
        base = S_CX + a * MAX_CREEP_POLES
        lag = 0.0
        for k in range(n):
            f = state[base + k]
            lag += w - f
            state[base + k] = f + params[P_CREEP_A + k] * (w - f)
        m = w - params[P_CREEP_GAIN] * lag
    if params[P_IDEAL] != 0.0:
        state[S_X + a] = m
        state[S_VX + a] = 0.0
    else:
        x = state[S_X + a]
        v = state[S_VX + a]
        state[S_X + a] = params[P_PHI00] * x + params[P_PHI01] * v + params[P_GAM0] * m
        state[S_VX + a] = params[P_PHI10] * x + params[P_PHI11] * v + params[P_GAM1] * m


@njit(cache=True)
def _drift_at(params: np.ndarray, t_s: float) -> tuple[float, float]:
    """Sample displacement ``(dx_nm, dy_nm)`` at plant time ``t_s`` (module docstring)."""
    vx = params[P_DRIFT_VX]
    vy = params[P_DRIFT_VY]
    w = params[P_DRIFT_W]
    if w == 0.0:
        dx = vx * t_s
        dy = vy * t_s
    else:
        s = math.sin(w * t_s) / w
        c = 2.0 * math.sin(0.5 * w * t_s) ** 2 / w  # (1 - cos wt) / w, no cancellation
        dx = vx * s - vy * c
        dy = vx * c + vy * s
    n = int(params[P_DRIFT_N])
    if n > 0:
        b = P_DRIFT_PTS
        if t_s <= params[b]:
            k = 0
            f = 0.0
        elif t_s >= params[b + 3 * (n - 1)]:
            k = n - 1
            f = 0.0
        else:
            k = 0
            while params[b + 3 * (k + 1)] <= t_s:
                k += 1
            t0 = params[b + 3 * k]
            f = (t_s - t0) / (params[b + 3 * (k + 1)] - t0)
        i = b + 3 * k
        if f > 0.0:
            dx += params[i + 1] + f * (params[i + 4] - params[i + 1])
            dy += params[i + 2] + f * (params[i + 5] - params[i + 2])
        else:
            dx += params[i + 1]
            dy += params[i + 2]
    return dx, dy


@njit(cache=True)
def _drift_many(params: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dx = np.empty(t_s.size)
    dy = np.empty(t_s.size)
    for k in range(t_s.size):
        dx[k], dy[k] = _drift_at(params, t_s[k])
    return dx, dy


@njit(cache=True)
def plant_step(
    state: np.ndarray,
    params: np.ndarray,
    x_set_nm: float,
    y_set_nm: float,
    noise: np.ndarray,
    kind: int,  # the surface's kind (spm_scan.sample.surface.KIND_*)
    sdata: np.ndarray,
    sparams: np.ndarray,
    out3: np.ndarray,
    scratch6: np.ndarray | None = None,
) -> bool:
    """Advance one control period; write measured (x, y, z) to ``out3``; False if off the sample.

    Parameters
    ----------
    state : ndarray, shape (N_STATE,)
        Plant state, updated in place.
    params : ndarray, shape (N_PARAMS,)
        From :func:`plant_arrays`.
    x_set_nm, y_set_nm : float
        Set-point held over this control period, nm.
    noise : ndarray, shape (>= N_NOISE,)
        Standard normal draws: x sensor, y sensor, height.
    kind, sdata, sparams
        The surface's kind (:attr:`~spm_scan.sample.surface.Surface.kind`) and its arrays.
    out3 : ndarray, shape (3,)
        Receives measured ``(x_nm, y_nm, z_nm)``; ``z_nm`` is NaN off the sample.
    scratch6 : ndarray, shape (6,), optional
        The kernel's output buffer; compiled tick loops pass one so that a tick allocates
        nothing (omitted: allocated here).

    Returns
    -------
    bool
        False when the actual tip position is outside the surface's domain.
    """
    buf = np.empty(6) if scratch6 is None else scratch6
    return plant_step_into(
        state, params, x_set_nm, y_set_nm, noise, kind, sdata, sparams, out3, buf
    )


# the caller owns ``buf`` (shape (6,), the kernel's output), so a tick allocates nothing, and
# every array, so the step is compiled without reference counting (spm_scan.base.compiled)
@njit(cache=True, **NO_REFCOUNTS)
def plant_step_into(
    state: np.ndarray,
    params: np.ndarray,
    x_set_nm: float,
    y_set_nm: float,
    noise: np.ndarray,
    kind: int,
    sdata: np.ndarray,
    sparams: np.ndarray,
    out3: np.ndarray,
    buf: np.ndarray,
) -> bool:
    """:func:`plant_step` with the kernel's scratch buffer given (the one implementation)."""
    _axis_step(state, params, 0, x_set_nm)
    _axis_step(state, params, 1, y_set_nm)
    state[S_TICK] += 1.0
    if params[P_DRIFT_ON] != 0.0:  # the sample has moved by d(t) under the tip
        dx, dy = _drift_at(params, state[S_TICK] * params[P_DT])
        on = surface_point(kind, sdata, sparams, state[S_X] - dx, state[S_Y] - dy, buf)
    else:
        on = surface_point(kind, sdata, sparams, state[S_X], state[S_Y], buf)
    if params[P_OPEN_LOOP] != 0.0:  # no sensor: the position known is the applied command
        out3[0] = state[S_UX] + params[P_SENSOR_NOISE] * noise[0]
        out3[1] = state[S_UY] + params[P_SENSOR_NOISE] * noise[1]
    else:
        out3[0] = state[S_X] + params[P_SENSOR_NOISE] * noise[0]
        out3[1] = state[S_Y] + params[P_SENSOR_NOISE] * noise[1]
    if on:
        if state[S_Z_READY] == 0.0:
            state[S_Z] = buf[0]
            state[S_Z_READY] = 1.0
        else:
            state[S_Z] += params[P_Z_ALPHA] * (buf[0] - state[S_Z])
        out3[2] = state[S_Z] + params[P_HEIGHT_NOISE] * noise[2]
    else:
        out3[2] = np.nan
    return on


# --------------------------------------------------------------------------------------
# open-loop responses (tests, figures)
# --------------------------------------------------------------------------------------
@njit(cache=True)
def _response_loop(state: np.ndarray, params: np.ndarray, u: np.ndarray) -> np.ndarray:
    n = u.size
    x = np.empty(n)
    noise = np.zeros(N_NOISE)
    out3 = np.empty(3)
    dummy = np.zeros((1, 1))
    for k in range(n):
        plant_step(state, params, u[k], u[k], noise, KIND_FLAT, dummy, dummy[0], out3)
        x[k] = state[S_X]
    return x


def plant_response(
    config: PlantConfig, dt_s: float, x_set_nm: np.ndarray, *, x0_nm: float | None = None
) -> np.ndarray:
    """Actual x trajectory of one axis for a set-point sequence, through :func:`plant_step`.

    Parameters
    ----------
    config : PlantConfig
        The physics.
    dt_s : float
        Control period, s.
    x_set_nm : ndarray, shape (n,)
        Set-point of each control period, nm (tick ``k`` holds ``x_set_nm[k]`` over
        ``((k - 1) dt, k dt]`` in the time base where the stage is at rest at ``t = 0``).
    x0_nm : float, optional
        Initial command (the stage starts at rest there); default ``x_set_nm[0]``.

    Returns
    -------
    ndarray, shape (n,)
        Actual (noise-free) position after each tick, nm.
    """
    u = np.ascontiguousarray(x_set_nm, dtype=float)
    if u.ndim != 1:
        raise ConfigError(f"x_set_nm: expected a 1-D array, got shape {u.shape}")
    if x0_nm is None:
        x0_nm = float(u[0]) if u.size else 0.0
    params, state = plant_arrays(config, dt_s, x0_nm, x0_nm)
    return _response_loop(state, params, u)
