"""The simulated plant's compiled kernels: piezo stage and probe as pure step functions.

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
  (:func:`~instruments.sim.drift.load_drift_profile` reads them from CSV or JSON).

Without drift the kernel is evaluated at ``(x, y)`` exactly as before.
:func:`drift_displacement_nm` is ``d(t)`` for evaluation (ground truth, never the controller).
The configuration (:class:`~instruments.sim.plant.PlantConfig`, its scanner classes and
their sources) is :mod:`instruments.sim.plant`.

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

import functools
import itertools
import math
from typing import Any

import numpy as np
from numba import njit
from scipy.linalg import expm

from instruments.sim.drift import MAX_DRIFT_POINTS
from instruments.sim.plant import MAX_CREEP_POLES, PlantConfig
from spm_scan.base.compiled import NO_REFCOUNTS
from spm_scan.base.errors import ConfigError, check_finite, check_positive
from spm_scan.sample.surface import KIND_FLAT, surface_point

__all__ = [
    "N_NOISE",
    "N_PARAMS",
    "N_STATE",
    "drift_displacement_nm",
    "drift_max_speed_nm_s",
    "plant_arrays",
    "plant_response",
    "plant_step",
    "plant_step_into",
]

#: standard normal draws consumed per tick: x sensor, y sensor, height
N_NOISE = 3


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
    phi, gam = _zero_order_hold(f0_hz, zeta, dt_s)
    return np.array(phi).reshape(2, 2), np.array(gam)


@functools.lru_cache(maxsize=64)
def _zero_order_hold(
    f0_hz: float, zeta: float, dt_s: float
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """:func:`_discretise`'s numbers, computed once per stage and period (``expm`` costs ~8 ms
    of CPU: a comparison builds ~200 stages of one plant)."""
    w0 = 2.0 * math.pi * f0_hz
    m = np.zeros((3, 3))
    m[0, 1] = 1.0
    m[1, 0] = -w0 * w0
    m[1, 1] = -2.0 * zeta * w0
    m[1, 2] = w0 * w0
    e = expm(m * dt_s)
    return tuple(e[:2, :2].ravel().tolist()), tuple(e[:2, 2].tolist())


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
