"""What every generator shares: the validated parameters, the seeded streams, one build path.

A generator is a :class:`Generator`: a name, a frozen parameters dataclass (validated in its
``__post_init__``, each message naming the parameter, the expected and the given value) and a
*layout* function that turns validated parameters and the layout stream into the noise-free
field, its exact extrema and the derived features.  :meth:`Generator.build` is the one path
from there to a :class:`SyntheticSample`: sample the field at the pixel centres, add the
seeded noise, write the metadata.

The parameters several generators share are described once, in :data:`_SHARED_DOC`: a
parameters class names them in its docstring as ``{image}`` (``n_px`` and ``pixel_size_nm``,
checked by :func:`_image`) and ``{noise_nm}`` (checked by :func:`_noise`), its summary ends
in ``{validated}``, and :func:`_shared_doc` fills them in.
"""

from __future__ import annotations

import hashlib
import inspect
import math
import numbers
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from dataclasses import field as dc_field
from typing import Any, Protocol, TypeVar

import numpy as np

from spm_scan.base.errors import ConfigError
from spm_scan.base.serial import jsonable
from spm_scan.base.units import pixel_to_xy
from spm_scan.sample.fields import HeightField
from spm_scan.sample.topography import MAX_PIXELS, Topography
from spm_scan.sample.truth import Extremum

__all__ = ["MIN_N_PX", "Generator", "GeneratorParams", "Layout", "SyntheticSample"]

#: Smallest image side accepted by the generators, px.
MIN_N_PX = 8
#: Largest image side accepted, px (``MAX_N_PX**2`` is the :class:`Topography` pixel limit).
MAX_N_PX = math.isqrt(MAX_PIXELS)


@dataclass(frozen=True, kw_only=True)
class SyntheticSample:
    """A synthetic topography and its exact ground truth.

    Attributes
    ----------
    topography : Topography
        The image: the noise-free function sampled at the pixel centres plus seeded noise,
        heights in nm, ``(n_px, n_px)``.
    extrema : tuple of Extremum
        Exact extrema of the noise-free continuous function, in the image's coordinates
        (nm), most prominent first; ``kind`` is ``max`` or ``min``.  What counts as a target
        and how ``prominence_nm`` is defined is documented per generator.
    kind : str
        The generator's name (a key of :data:`GENERATORS`).
    params : dict
        Every parameter of the generator, JSON-serialisable (also in the metadata).
    field : HeightField
        The noise-free continuous function (analytic derivatives); not part of equality.
    """

    topography: Topography
    extrema: tuple[Extremum, ...]
    kind: str
    params: dict[str, Any]
    field: HeightField = dc_field(compare=False, repr=False)


# --------------------------------------------------------------------------------------
# the parameters' shared descriptions (numpydoc entries, written once)
# --------------------------------------------------------------------------------------
#: What a parameters class's docstring says of the parameters several generators share, by
#: placeholder (``{image}`` in the docstring, on a line of its own in the Attributes section).
_SHARED_DOC = {
    "validated": "validated on construction (one message per bad\nvalue, naming it).",
    "image": (
        f"n_px : int\n    Image side, px (>= {MIN_N_PX}).\n"
        "pixel_size_nm : float\n    Pixel side, nm."
    ),
    "noise_nm": "noise_nm : float\n    Standard deviation of the white pixel noise, nm (>= 0).",
}

_T = TypeVar("_T", bound=type)


def _shared_doc(cls: _T) -> _T:
    """Fill the ``{image}``-style placeholders of a parameters class's docstring from
    :data:`_SHARED_DOC` (the docstring is returned dedented, as :func:`inspect.cleandoc`)."""
    if cls.__doc__ is not None:  # None under ``python -OO``
        cls.__doc__ = inspect.cleandoc(cls.__doc__).format_map(_SHARED_DOC)
    return cls


# --------------------------------------------------------------------------------------
# parameter validation (messages name the parameter, the expected and the given value)
# --------------------------------------------------------------------------------------
def _int(name: str, value: Any, *, minimum: int, maximum: int | None = None) -> int:
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if ok and value >= minimum and (maximum is None or value <= maximum):
        return int(value)
    bound = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
    raise ConfigError(f"{name}: expected an integer {bound}, got {value!r}")


def _real(
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """A finite real number within ``[low, high]`` (either end optionally open)."""
    v: float | None = None
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        v = float(value)
    ok = v is not None and math.isfinite(v)
    if ok and low is not None:
        ok = v > low if low_open else v >= low  # type: ignore[operator]
    if ok and high is not None:
        ok = v < high if high_open else v <= high  # type: ignore[operator]
    if ok:
        return v  # type: ignore[return-value]
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        parts.append(f"{'<' if high_open else '<='} {high:g}")
    bound = (" " + " and ".join(parts)) if parts else ""
    raise ConfigError(f"{name}: expected a finite number{bound}, got {value!r}")


def _pair(name: str, value: Any, *, positive: bool) -> tuple[float, float]:
    """``(a, b)`` of finite numbers; a single number ``v`` means ``(v, v)``."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        value = (value, value)
    what = "(low, high) with 0 < low <= high" if positive else "(x, y) of finite numbers"
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise ConfigError(f"{name}: expected {what}, got {value!r}")
    try:
        a = _real(name, value[0], low=0.0 if positive else None, low_open=positive)
        b = _real(name, value[1], low=0.0 if positive else None, low_open=positive)
    except ConfigError:
        raise ConfigError(f"{name}: expected {what}, got {value!r}") from None
    if positive and a > b:
        raise ConfigError(f"{name}: expected {what}, got {value!r}")
    return a, b


def _seed(value: Any) -> int:
    return _int("seed", value, minimum=0)


def _noise(value: Any) -> float:
    """``noise_nm``, the white pixel noise's standard deviation, nm (>= 0)."""
    return _real("noise_nm", value, low=0.0)


def _set(params: Any, **values: Any) -> None:
    """Store validated values on a frozen parameters dataclass (in its ``__post_init__``)."""
    for name, value in values.items():
        object.__setattr__(params, name, value)


def _image(n_px: Any, pixel_size_nm: Any) -> tuple[int, float]:
    """The image side (px) and pixel (nm) every generator takes, validated."""
    n = _int("n_px", n_px, minimum=MIN_N_PX, maximum=MAX_N_PX)
    px = _real("pixel_size_nm", pixel_size_nm, low=0.0, low_open=True)
    return n, px


def _resolved(name: str, value: Any, px: float, what: str) -> float:
    """A length > 0 nm of at least 4 pixels of ``px`` nm, so that ``what`` is resolved."""
    v = _real(name, value, low=0.0, low_open=True)
    if v < 4 * px:
        raise ConfigError(
            f"{name}: expected >= 4 pixels = {4 * px:g} nm so that {what} resolved, got {value!r}"
        )
    return v


# --------------------------------------------------------------------------------------
# shared machinery
# --------------------------------------------------------------------------------------
def _streams(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent layout and noise generators from one seed."""
    layout, noise = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(layout), np.random.default_rng(noise)


def _pixel_centres(n_px: int, px: float, origin: tuple[float, float]) -> tuple[Any, Any]:
    rows, cols = np.mgrid[0:n_px, 0:n_px]
    return pixel_to_xy(rows, cols, px, origin)


def _centre_bounds(
    n_px: int, px: float, origin: tuple[float, float]
) -> tuple[float, float, float, float]:
    """``(x_min, x_max, y_min, y_max)`` of the pixel centres, nm."""
    xa, ya = pixel_to_xy(0, 0, px, origin)
    xb, yb = pixel_to_xy(n_px - 1, n_px - 1, px, origin)
    return float(xa), float(xb), float(ya), float(yb)


def _newton(
    fld: HeightField,
    x0: np.ndarray,
    y0: np.ndarray,
    *,
    kind: str,
    cap_nm: float,
    scale_nm: float,
    iterations: int = 100,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised Newton iteration for stationary points of ``fld`` (analytic Hessian).

    ``kind`` is ``max``, ``min`` or ``saddle``; where the Hessian has the wrong signature a
    gradient ascent (``max``) or descent (``min``) step of length ``cap_nm`` is taken instead.
    Steps are capped at ``cap_nm``.  Returns ``(x, y, converged)``: converged where the last
    full Newton step is below ``1e-10 * scale_nm`` and the Hessian has the right signature.
    """
    x = np.array(x0, dtype=float).reshape(-1)
    y = np.array(y0, dtype=float).reshape(-1)
    last = np.full(x.size, np.inf)
    for _ in range(iterations):
        d = fld.derivatives(x, y)
        gx, gy, hxx, hxy, hyy = d[1], d[2], d[3], d[4], d[5]
        det = hxx * hyy - hxy * hxy
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = -(hyy * gx - hxy * gy) / det
            sy = -(hxx * gy - hxy * gx) / det
        if kind == "max":
            good = (det > 0) & (hxx < 0)
        elif kind == "min":
            good = (det > 0) & (hxx > 0)
        else:
            good = det < 0
        last = np.where(good, np.hypot(sx, sy), np.inf)
        if kind != "saddle":
            sign = 1.0 if kind == "max" else -1.0
            gn = np.hypot(gx, gy)
            with np.errstate(divide="ignore", invalid="ignore"):
                fx = np.where(gn > 0, sign * cap_nm * gx / gn, 0.0)
                fy = np.where(gn > 0, sign * cap_nm * gy / gn, 0.0)
            sx = np.where(good, sx, fx)
            sy = np.where(good, sy, fy)
        sx = np.nan_to_num(sx, nan=0.0, posinf=0.0, neginf=0.0)
        sy = np.nan_to_num(sy, nan=0.0, posinf=0.0, neginf=0.0)
        n = np.hypot(sx, sy)
        f = np.where(n > cap_nm, cap_nm / np.where(n > 0, n, 1.0), 1.0)
        x, y = x + sx * f, y + sy * f
        if np.all(last < 1e-13 * scale_nm):
            break
    return x, y, last < 1e-10 * scale_nm


def _inside(x: np.ndarray, y: np.ndarray, bounds: tuple[float, float, float, float]) -> np.ndarray:
    x0, x1, y0, y1 = bounds
    return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)


# --------------------------------------------------------------------------------------
# the generator: parameters -> layout -> sample
# --------------------------------------------------------------------------------------
class GeneratorParams(Protocol):
    """What the build path reads of a generator's parameters (each generator adds its own)."""

    @property
    def n_px(self) -> int: ...

    @property
    def pixel_size_nm(self) -> float: ...

    @property
    def noise_nm(self) -> float: ...

    @property
    def seed(self) -> int | None: ...


@dataclass(frozen=True, kw_only=True)
class Layout:
    """What a generator's layout function derives from its parameters.

    Attributes
    ----------
    field : HeightField
        The noise-free continuous height function.
    origin_nm : (float, float)
        Outer corner of pixel ``(0, 0)``, nm.
    extrema : sequence of Extremum
        The exact extrema listed as targets (any order: the build sorts them).
    features : dict
        The derived layout for the metadata (JSON-serialisable after :func:`jsonable`).
    """

    field: HeightField
    origin_nm: tuple[float, float]
    extrema: Sequence[Extremum]
    features: dict[str, Any]


@dataclass(frozen=True)
class Generator:
    """One synthetic-sample generator: its name, its parameters and its layout.

    Calling it with keyword parameters validates them (unknown names and bad values are a
    :class:`ConfigError`) and builds the sample (:meth:`build`).

    Attributes
    ----------
    name : str
        The key of :data:`~spm_scan.sample.synthetic.GENERATORS` (``source`` is
        ``synthetic:<name>``).
    params : type
        The frozen parameters dataclass (defaults, validation in ``__post_init__``).
    layout : callable
        ``layout(params, layout_rng) -> Layout``; ``layout_rng`` is None for a generator
        without a seed.
    """

    name: str
    params: type
    layout: Callable[[Any, np.random.Generator | None], Layout]

    def __call__(self, **params: Any) -> SyntheticSample:
        known = [f.name for f in fields(self.params)]
        unknown = sorted(set(params) - set(known))
        if unknown:
            raise ConfigError(
                f"{self.name}: unknown parameter(s) {unknown}; expected some of {known}, "
                f"got {sorted(params)}"
            )
        return self.build(self.params(**params))

    def build(self, p: GeneratorParams) -> SyntheticSample:
        """Lay the sample out, sample the field at the pixel centres, add noise, wrap it up.

        ``seed`` feeds two independent streams, the layout's and the noise's, so the same seed
        gives the same layout whatever ``noise_nm`` is.
        """
        layout_rng, noise_rng = _streams(p.seed) if p.seed is not None else (None, None)
        lay = self.layout(p, layout_rng)
        x, y = _pixel_centres(p.n_px, p.pixel_size_nm, lay.origin_nm)
        h = np.ascontiguousarray(lay.field.height_nm(x, y), dtype=np.float64)
        if p.noise_nm > 0 and noise_rng is not None:
            h = h + noise_rng.normal(0.0, p.noise_nm, h.shape)
        params_j = jsonable({f.name: getattr(p, f.name) for f in fields(self.params)})
        meta = {
            "source": f"synthetic:{self.name}",
            "sha256": hashlib.sha256(h.tobytes()).hexdigest(),
            "format": "synthetic",
            "channel": "Height",
            "z_units_in_file": "nm",
            "xy_units_in_file": "nm",
            "processing": [],
            "params": params_j,
            "features": jsonable(lay.features),
        }
        topo = Topography(
            height_nm=h, pixel_size_nm=p.pixel_size_nm, origin_nm=lay.origin_nm, metadata=meta
        )
        ordered = tuple(sorted(lay.extrema, key=lambda e: -e.prominence_nm))
        return SyntheticSample(
            topography=topo, extrema=ordered, kind=self.name, params=params_j, field=lay.field
        )
