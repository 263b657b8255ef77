"""The simulated plant's configuration: :class:`PlantConfig` and the scanner classes.

:class:`PlantConfig` holds the physical parameters of the simulated stage and probe (both axes
alike), validated field by field; :mod:`instruments.sim.kernels` turns one into the compiled
plant's parameter vector, whose physics its docstring states.  The scanner classes
(:data:`SCANNER_CLASSES`) are its documented presets, with :func:`choose_scanner` (``--plant
auto``) picking one for a sample; they live here because :meth:`PlantConfig.realistic`,
:meth:`PlantConfig.named` and :meth:`PlantConfig.for_sample` build from them and every class
builds a :class:`PlantConfig`.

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

"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from instruments.sim.drift import check_drift_profile, check_drift_velocity
from spm_scan.base.errors import ConfigError, check_finite, check_positive

if TYPE_CHECKING:
    from spm_scan.sample.topography import Topography

log = logging.getLogger(__name__)

__all__ = [
    "AUTO_MAX_FILL",
    "MAX_CREEP_POLES",
    "PLANT_CHOICES",
    "SCANNER_ALIASES",
    "SCANNER_CLASSES",
    "PlantConfig",
    "ScannerClass",
    "choose_scanner",
    "scanner_class",
    "scanner_for",
]

#: most creep poles per axis (decades of creep time constants)
MAX_CREEP_POLES = 6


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
        set_(self, "drift_nm_s", check_drift_velocity(self.drift_nm_s))
        set_(self, "drift_turn_rad_s", check_finite("drift_turn_rad_s", self.drift_turn_rad_s))
        set_(self, "drift_profile", check_drift_profile(self.drift_profile))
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
