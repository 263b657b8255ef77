"""The survey's design (ours, docs/explore.md): from what the probe measured at the start and
from the smallest feature asked for, never from the image.

``explore`` starts, like every climb, with the probe (a dwell and a test loop:
:mod:`spm_scan.control.probe`), then draws a sparse survey over the region whose samples are
gridded into a map; the map's peaks that clear the asked prominence by a margin the measured
noise cannot fake become candidates for the climb.  The design fixes:

* **line spacing** ``s = SPACING_PER_SIZE * D`` for the smallest feature diameter ``D`` asked
  for (``--feature-size-nm``; the diameter at half its prominence): every top then lies within
  ``s / 2 = 0.375 D`` of a line, where a Gaussian of that diameter is still at 68 % of its
  height, so even a feature of prominence ``H`` shows on the map above the candidate threshold
  (half of ``H``) and its map peak lies well inside the basin the climb starts in.  Chosen by
  measurement (docs/explore.md): at ``0.5 D`` the same features were found with 35 % more
  path; at ``1.0 D`` (a top up to ``D / 2`` off its line, at half its height) pto-particles lost
  2 of 15 and ibw-grains a third of its grains at the candidate stage.  Without ``D`` the
  default is :func:`default_feature_size_nm`, a fraction of the region (no image needed);
* **the survey's tip speed**: ``SAMPLES_PER_SIZE`` samples per ``D`` along a line (the map's
  gridding resolves a feature with room to spare), the z feedback's lag and the stage's
  tracking lag each at most ``LAG_FRACTION * D`` along the line, and, when ``H`` is given,
  enough samples that the map's noise stays below a tenth of the candidate threshold;
* **the map's pixel**: ``s / 2`` (two pixels per line spacing);
* **the candidate threshold**: a map peak is a candidate when its prominence is at least
  ``CANDIDATE_FRACTION * H`` (the survey sees a top up to ``s / 2`` off its line, and the climb
  measures the prominence again) *and* at least ``NOISE_SIGMAS`` standard errors of the
  map's height difference between the peak and its saddle (:func:`candidate_floor_nm`);
* **the asked prominence** ``H`` (``--min-prominence-nm``); without it
  ``DEFAULT_PROMINENCE_FRACTION`` of the height range the survey itself measures (its 0.5-99.9
  percentiles, as ``compare`` takes on an image), decided after the survey;
* **the feature size the survey measures** (only when ``D`` was not given): the default ``D``
  is a guess from the region, so the first pass measures it.  Along a survey line the samples
  are dense (``SAMPLES_PER_SIZE`` per ``D``) where the lines are sparse, so every feature a line
  crosses shows in the line's profile with its width: the profile's peaks whose prominence
  clears the candidate threshold and the noise (:func:`measure_feature_size`, SciPy's
  ``find_peaks`` and its widths at half prominence) give the median width, which is ``D`` as
  defined above (a Gaussian's section along any line has the Gaussian's own width, whatever
  its offset; a crowded field's peaks are measured from the saddles between them, so their
  width falls with their pitch).  When it is below ``REFINE_BELOW`` of the ``D`` the pass was
  designed for, a second pass fills in lines between the first's, at the spacing and speed
  designed for the measured size (:func:`refined_feature_size_nm`, :func:`infill_design`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from spm_scan.base.errors import ConfigError, check_positive
from spm_scan.control.probe import ProbeMeasurement

__all__ = [
    "CANDIDATE_FRACTION",
    "DEFAULT_PROMINENCE_FRACTION",
    "DEFAULT_SIZE_PER_REGION",
    "LAG_FRACTION",
    "MAX_SLOWDOWN",
    "MIN_PEAK_SAMPLES",
    "MIN_PROFILE_PEAKS",
    "MIN_SIZE_PX",
    "NOISE_SIGMAS",
    "REFINE_BELOW",
    "SAMPLES_PER_SIZE",
    "SPACING_PER_SIZE",
    "VISIBLE_WIDTH_PER_SIZE",
    "WINDOW_PER_SIZE",
    "FeatureSize",
    "SurveyDesign",
    "candidate_floor_nm",
    "default_feature_size_nm",
    "default_prominence_nm",
    "design_survey",
    "infill_design",
    "infill_is_local",
    "measure_feature_size",
    "refined_feature_size_nm",
]

#: line spacing over the smallest feature diameter
SPACING_PER_SIZE = 0.75
#: samples per smallest feature diameter along a survey line
SAMPLES_PER_SIZE = 32.0
#: the noise bound slows the survey by at most this factor below the sampling bound
MAX_SLOWDOWN = 8.0
#: the z feedback's and the stage's lag may shift a line's heights by this fraction of D
LAG_FRACTION = 0.02
#: without --feature-size-nm: this fraction of the region's shorter side ...
DEFAULT_SIZE_PER_REGION = 1.0 / 32.0
#: ... but at least this many scan pixels (the climbing orbit is one pixel)
MIN_SIZE_PX = 4.0
#: a map peak is a candidate at this fraction of the asked prominence ...
CANDIDATE_FRACTION = 0.5
#: ... and at this many standard errors of the map's peak-to-saddle height difference
NOISE_SIGMAS = 5.0
#: without --min-prominence-nm: this fraction of the height range the survey measured
DEFAULT_PROMINENCE_FRACTION = 0.2
#: a first pass that measures features narrower than this fraction of its D gets an in-fill
REFINE_BELOW = 0.75
#: the line profiles measure the feature size from at least this many peaks
MIN_PROFILE_PEAKS = 8
#: a profile peak narrower than this many samples at half its prominence is not a feature
MIN_PEAK_SAMPLES = 3.0
#: a profile peak's prominence is taken within this many D of path around it
WINDOW_PER_SIZE = 2.0
#: features at least this wide (in D) show on a first-pass line wherever they are
#: (:func:`infill_is_local`): 2 sqrt(2 ln 2) / (2 sqrt(2 ln 3)) * SPACING_PER_SIZE
VISIBLE_WIDTH_PER_SIZE = (
    2.0 * math.sqrt(2.0 * math.log(2.0)) / (2.0 * math.sqrt(2.0 * math.log(3.0))) * SPACING_PER_SIZE
)


def default_feature_size_nm(
    region_nm: tuple[float, float, float, float], pixel_size_nm: float
) -> float:
    """The smallest feature diameter looked for when none is given, nm: ``DEFAULT_SIZE_PER_REGION``
    of the region's shorter side, at least ``MIN_SIZE_PX`` scan pixels."""
    x0, y0, x1, y1 = region_nm
    return max(DEFAULT_SIZE_PER_REGION * min(x1 - x0, y1 - y0), MIN_SIZE_PX * pixel_size_nm)


def default_prominence_nm(z_nm: np.ndarray) -> float:
    """``DEFAULT_PROMINENCE_FRACTION`` of the survey's height range (0.5-99.9 percentiles), nm."""
    z = np.asarray(z_nm, float)
    z = z[np.isfinite(z)]
    if z.size == 0:
        return math.nan
    lo, hi = np.percentile(z, [0.5, 99.9])
    return DEFAULT_PROMINENCE_FRACTION * float(hi - lo)


def candidate_floor_nm(peak_se_nm: np.ndarray, saddle_se_nm: np.ndarray) -> np.ndarray:
    """The prominence the map's own noise could fake, ``NOISE_SIGMAS`` standard errors of the
    peak-minus-saddle difference (the two map errors taken as independent), nm."""
    return NOISE_SIGMAS * np.hypot(np.asarray(peak_se_nm, float), np.asarray(saddle_se_nm, float))


@dataclass(frozen=True, kw_only=True)
class SurveyDesign:
    """What the survey does, and why (recorded in ``/entry/explore/design``).

    Attributes
    ----------
    pattern : str
        ``serpentine``, ``spiral`` or ``mupath`` (:mod:`spm_scan.engine.survey`).
    region_nm : (float, float, float, float)
        ``(x0, y0, x1, y1)`` covered, nm.
    feature_size_nm : float
        ``D``, the smallest feature diameter looked for, nm.
    feature_size_given : bool
        ``D`` was given (else :func:`default_feature_size_nm`).
    spacing_nm : float
        Line spacing (spiral: pitch), nm.
    speed_nm_s : float
        The survey's (and the travel's) tip speed, nm/s.
    speed_limited_by : str
        ``sampling``, ``z-lag``, ``stage-lag`` or ``noise``: which bound set it.
    grid_pixel_nm : float
        Pixel of the map the candidates are found on, nm.
    min_prominence_nm : float
        ``H`` when given; NaN until the survey has measured the height range.
    candidate_fraction, noise_sigmas : float
        The candidate threshold's two parts (module docstring).
    noise_nm, slope : float
        What the probe measured (height noise per sample, slope at the start).
    dt_s : float
        Control period, s.
    notes : tuple of str
        What limited the design, in words.
    """

    pattern: str
    region_nm: tuple[float, float, float, float]
    feature_size_nm: float
    feature_size_given: bool
    spacing_nm: float
    speed_nm_s: float
    speed_limited_by: str
    grid_pixel_nm: float
    min_prominence_nm: float
    candidate_fraction: float
    noise_sigmas: float
    noise_nm: float
    slope: float
    dt_s: float
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["region_nm"] = list(self.region_nm)
        d["notes"] = list(self.notes)
        return d


def design_survey(
    probe: ProbeMeasurement,
    *,
    region_nm: tuple[float, float, float, float],
    pixel_size_nm: float,
    dt_s: float,
    feature_size_nm: float | None = None,
    min_prominence_nm: float | None = None,
    pattern: str = "serpentine",
    spacing_per_size: float = SPACING_PER_SIZE,
    stage_f0_hz: float = math.inf,
    z_bandwidth_hz: float = math.inf,
) -> SurveyDesign:
    """The survey's design from the probe and the feature asked for (module docstring).

    Parameters
    ----------
    probe : ProbeMeasurement
        Noise and slope measured at the survey's start.
    region_nm : (float, float, float, float)
        ``(x0, y0, x1, y1)``, nm.
    pixel_size_nm : float
        The scan's resolution (the climbing orbit is one pixel), nm.
    dt_s : float
        Control period, s.
    feature_size_nm, min_prominence_nm : float or None
        ``D`` and ``H`` as asked (None: the defaults of the module docstring).
    pattern : str
        Survey pattern.
    spacing_per_size : float
        Line spacing over ``D``.
    stage_f0_hz, z_bandwidth_hz : float
        The stage's resonance and the z feedback's bandwidth (inf: unknown or ideal).
    """
    x0, y0, x1, y1 = (float(v) for v in region_nm)
    check_positive("pixel_size_nm", pixel_size_nm)
    check_positive("dt_s", dt_s)
    check_positive("spacing_per_size", spacing_per_size)
    given = feature_size_nm is not None
    d = (
        float(feature_size_nm)
        if feature_size_nm is not None
        else default_feature_size_nm(region_nm, pixel_size_nm)
    )
    check_positive("feature_size_nm", d)
    if d > min(x1 - x0, y1 - y0):
        raise ConfigError(
            f"--feature-size-nm: {d:.6g} nm is larger than the region's shorter side "
            f"({min(x1 - x0, y1 - y0):.6g} nm)"
        )
    notes: list[str] = []
    if not given:
        notes.append(
            f"feature size {d:.4g} nm by default ({DEFAULT_SIZE_PER_REGION:.4g} of the region's "
            f"shorter side, at least {MIN_SIZE_PX:g} px); give --feature-size-nm for smaller features"
        )
    spacing = spacing_per_size * d
    bounds = {"sampling": d / (SAMPLES_PER_SIZE * dt_s)}
    if math.isfinite(z_bandwidth_hz) and z_bandwidth_hz > 0:
        bounds["z-lag"] = 2.0 * math.pi * z_bandwidth_hz * LAG_FRACTION * d
    if math.isfinite(stage_f0_hz) and stage_f0_hz > 0:
        bounds["stage-lag"] = 2.0 * math.pi * stage_f0_hz * LAG_FRACTION * d
    h = math.nan
    if min_prominence_nm is not None:
        h = check_positive("min_prominence_nm", min_prominence_nm)
        sigma = probe.noise_nm
        if sigma > 0:
            # map noise ~ sigma sqrt(4 V dt / D) over a quarter of D of line; at most a tenth
            # of the candidate threshold CANDIDATE_FRACTION * H
            allowed = CANDIDATE_FRACTION * h / (10.0 * sigma)
            bounds["noise"] = allowed**2 * d / (4.0 * dt_s)
    which = min(bounds, key=lambda k: bounds[k])
    speed = bounds[which]
    slowest = bounds["sampling"] / MAX_SLOWDOWN
    if speed < slowest:  # only the noise bound gets here: H is close to the noise
        notes.append(
            f"the asked prominence {h:.4g} nm is close to the measured noise {probe.noise_nm:.3g} nm: "
            f"the map would need a survey at {speed:.3g} nm/s; held at {slowest:.4g} nm/s (the "
            "candidates' noise margin then decides what the map shows)"
        )
        speed = slowest
    elif which != "sampling":
        notes.append(f"survey speed {speed:.4g} nm/s set by the {which} bound")
    if not probe.slope_significant:
        notes.append("no slope above the noise at the start: a flat start, as expected")
    return SurveyDesign(
        pattern=pattern,
        region_nm=(x0, y0, x1, y1),
        feature_size_nm=d,
        feature_size_given=given,
        spacing_nm=spacing,
        speed_nm_s=speed,
        speed_limited_by=which,
        grid_pixel_nm=0.5 * spacing,
        min_prominence_nm=h,
        candidate_fraction=CANDIDATE_FRACTION,
        noise_sigmas=NOISE_SIGMAS,
        noise_nm=probe.noise_nm,
        slope=probe.slope,
        dt_s=dt_s,
        notes=tuple(notes),
    )


@dataclass(frozen=True, kw_only=True)
class FeatureSize:
    """The feature size a survey pass measured in its line profiles (:func:`measure_feature_size`).

    Attributes
    ----------
    width_nm : float
        Median width at half prominence of the profile's peaks, nm (NaN: fewer than
        ``MIN_PROFILE_PEAKS`` peaks).
    peaks : int
        Peaks that cleared the threshold.
    threshold_nm : float
        The prominence a profile peak needed, nm.
    at : ndarray of int, shape (peaks,)
        Where the peaks are in the profile (indices of its samples).
    """

    width_nm: float
    peaks: int
    threshold_nm: float
    at: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def measure_feature_size(
    z_nm: np.ndarray,
    step_nm: float,
    *,
    min_prominence_nm: float,
    noise_nm: float,
    window_nm: float = math.inf,
) -> FeatureSize:
    """The feature size in a survey's line profiles (module docstring), nm.

    Parameters
    ----------
    z_nm : ndarray, shape (n,)
        The heights in the order the survey took them (one profile along its path; the short
        turns between lines count as path).
    step_nm : float
        Path between consecutive samples, nm.
    min_prominence_nm : float
        The prominence a peak of the profile needs (the candidate threshold), nm; raised to
        ``NOISE_SIGMAS`` standard errors of a two-sample difference of the measured noise.
    noise_nm : float
        Height noise per sample, nm.
    window_nm : float
        A peak's prominence is taken within this much path around it (SciPy's ``wlen``; the
        pass passes ``WINDOW_PER_SIZE`` times its ``D``): on a tilted sample a peak's base
        would otherwise be far down the slope, and its width at half that prominence the
        slope's, not the feature's.
    """
    from scipy.signal import find_peaks  # here: scipy.signal takes 0.6 s to import

    z = np.asarray(z_nm, float)
    z = z[np.isfinite(z)]
    threshold = max(float(min_prominence_nm), NOISE_SIGMAS * math.sqrt(2.0) * float(noise_nm))
    if z.size < 3 or not (math.isfinite(threshold) and threshold > 0 and step_nm > 0):
        return FeatureSize(width_nm=math.nan, peaks=0, threshold_nm=threshold)
    wlen = max(3, int(window_nm / step_nm)) if math.isfinite(window_nm) else None
    at, props = find_peaks(
        z, prominence=threshold, width=MIN_PEAK_SAMPLES, rel_height=0.5, wlen=wlen
    )
    widths = np.asarray(props.get("widths", np.zeros(0)), float)
    n = int(widths.size)
    width = float(np.median(widths)) * step_nm if n >= MIN_PROFILE_PEAKS else math.nan
    return FeatureSize(width_nm=width, peaks=n, threshold_nm=threshold, at=np.asarray(at, np.int64))


def infill_is_local(designed_nm: float, measured: FeatureSize) -> bool:
    """Features this wide cannot hide between the first pass's lines: a Gaussian of width
    ``w`` centred half a spacing ``s / 2`` from the nearest line keeps ``exp(-(s/2)^2 / (2
    sigma^2))`` of its height there, at least a third (a target of ``1.5 H`` still shows above
    the ``H / 2`` threshold) when ``w >= VISIBLE_WIDTH_PER_SIZE * D`` (``s = 0.75 D``).  Then
    the in-fill need only cover the line peaks the first pass saw
    (:func:`spm_scan.engine.survey.local_infill_path`)."""
    return bool(measured.width_nm >= VISIBLE_WIDTH_PER_SIZE * designed_nm)


def refined_feature_size_nm(
    designed_nm: float, measured: FeatureSize, pixel_size_nm: float
) -> float | None:
    """The feature size of an in-fill pass, nm, or None when the first pass is fine enough:
    the measured width, at least ``MIN_SIZE_PX`` scan pixels, when that is below
    ``REFINE_BELOW`` of the size the first pass was designed for."""
    if not math.isfinite(measured.width_nm):
        return None
    d = max(measured.width_nm, MIN_SIZE_PX * pixel_size_nm)
    return d if d < REFINE_BELOW * designed_nm else None


def infill_design(first: SurveyDesign, second: SurveyDesign, measured: FeatureSize) -> SurveyDesign:
    """The in-fill pass: ``second`` (designed for the measured size) with its spacing brought to
    an integer division of ``first``'s (``k - 1`` lines between two of the first's, ``k =
    ceil(s1 / s2)``), the map's pixel with it, and why in its notes."""
    k = max(2, math.ceil(first.spacing_nm / second.spacing_nm - 1e-9))
    spacing = first.spacing_nm / k
    note = (
        f"feature size {second.feature_size_nm:.4g} nm measured by the first pass (median width "
        f"at half prominence of {measured.peaks} peaks of its line profiles, "
        f"{measured.width_nm:.4g} nm), below {REFINE_BELOW:g} of its {first.feature_size_nm:.4g} nm:"
        f" {k - 1} line(s) filled in between two of its lines, {spacing:.4g} nm apart"
    )
    return replace(
        second,
        feature_size_given=False,
        spacing_nm=spacing,
        grid_pixel_nm=0.5 * spacing,
        notes=(note, *(n for n in second.notes if not n.startswith("feature size"))),
    )
