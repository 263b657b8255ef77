"""1-D profiles: ``calibration_grating`` (ridges and trenches) and ``terraces`` (atomic steps).

Both are straight, Gaussian-blurred edges (:class:`~spm_scan.sample.fields.EdgeProfileField`)
normal to one direction; neither has isolated extrema (ridges and terraces are lines).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import ndtri

from spm_scan.base.errors import ConfigError
from spm_scan.sample.fields import GAUSSIAN_CUTOFF_SIGMAS, EdgeProfileField
from spm_scan.sample.synthetic._common import (
    Generator,
    Layout,
    SyntheticSample,
    _centre_bounds,
    _image,
    _int,
    _noise,
    _real,
    _resolved,
    _seed,
    _set,
    _shared_doc,
)

__all__ = [
    "CALIBRATION_GRATING",
    "TERRACES",
    "CalibrationGratingParams",
    "TerracesParams",
    "calibration_grating",
    "terraces",
]

#: ``edge_nm`` is the 10-90 % rise distance of an edge; a Gaussian-blurred step of standard
#: deviation ``s`` rises 10-90 % over ``2 * ndtri(0.9) * s`` (= 2.563 s).
EDGE_10_90_PER_SIGMA = float(2.0 * ndtri(0.9))


def _s_span(bounds: tuple[float, float, float, float], angle: float) -> float:
    """Half the extent of the pixel-centre rectangle along direction ``angle``, nm."""
    hw, hh = 0.5 * (bounds[1] - bounds[0]), 0.5 * (bounds[3] - bounds[2])
    return hw * abs(math.cos(angle)) + hh * abs(math.sin(angle))


# --------------------------------------------------------------------------------------
# calibration grating
# --------------------------------------------------------------------------------------
@_shared_doc
@dataclass(frozen=True, kw_only=True)
class CalibrationGratingParams:
    """Parameters of :func:`calibration_grating`, {validated}

    Attributes
    ----------
    {image}
    pitch_nm : float
        Period, nm (>= 4 px).
    depth_nm : float
        Ridge height above the trench floor, nm.
    duty : float
        Ridge width over the pitch, in ``(0, 1)``.
    edge_nm : float
        10-90 % width of each edge, nm; ridges and trenches must be at least twice as wide
        so that they reach full height.
    angle_rad : float
        Direction of the grating vector (normal to the ridges) from +x toward +y, rad.
    {noise_nm}
    seed : int
        Seed of the noise (the layout is deterministic).
    """

    n_px: int = 256
    pixel_size_nm: float = 20.0
    pitch_nm: float = 1000.0
    depth_nm: float = 100.0
    duty: float = 0.5
    edge_nm: float = 40.0
    angle_rad: float = 0.0
    noise_nm: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        n, px = _image(self.n_px, self.pixel_size_nm)
        pitch = _resolved("pitch_nm", self.pitch_nm, px, "the grating is")
        depth = _real("depth_nm", self.depth_nm, low=0.0, low_open=True)
        dut = _real("duty", self.duty, low=0.0, high=1.0, low_open=True, high_open=True)
        edge = _real("edge_nm", self.edge_nm, low=0.0, low_open=True)
        narrow = min(dut, 1.0 - dut) * pitch
        if edge > 0.5 * narrow:
            raise ConfigError(
                f"edge_nm: expected <= min(duty, 1 - duty) * pitch_nm / 2 = {0.5 * narrow:g} nm "
                f"so that ridges and trenches reach full height, got {self.edge_nm!r}"
            )
        _set(
            self,
            n_px=n,
            pixel_size_nm=px,
            pitch_nm=pitch,
            depth_nm=depth,
            duty=dut,
            edge_nm=edge,
            angle_rad=_real("angle_rad", self.angle_rad),
            noise_nm=_noise(self.noise_nm),
            seed=_seed(self.seed),
        )


def _grating_layout(p: CalibrationGratingParams, rng: np.random.Generator | None) -> Layout:
    n, px, pitch, depth = p.n_px, p.pixel_size_nm, p.pitch_nm, p.depth_nm
    dut, edge, angle = p.duty, p.edge_nm, p.angle_rad
    origin = (0.0, 0.0)
    bounds = _centre_bounds(n, px, origin)
    centre = (0.5 * (bounds[0] + bounds[1]), 0.5 * (bounds[2] + bounds[3]))
    sigma = edge / EDGE_10_90_PER_SIGMA
    reach = _s_span(bounds, angle) + GAUSSIAN_CUTOFF_SIGMAS * sigma + pitch
    k = np.arange(-math.ceil(reach / pitch), math.ceil(reach / pitch) + 1)
    ridges = k * pitch
    half = 0.5 * dut * pitch
    edges = np.column_stack([ridges - half, ridges + half]).ravel()
    steps = np.tile([depth, -depth], ridges.size)
    fld = EdgeProfileField(
        angle_rad=angle,
        reference_nm=centre,
        edges_nm=edges,
        steps_nm=steps,
        edge_sigma_nm=sigma,
        bounds_nm=bounds,
        description=f"grating pitch {pitch:g} nm depth {depth:g} nm duty {dut:g}",
    )
    span = _s_span(bounds, angle)
    visible = np.abs(ridges) <= span + half
    features = {
        "type": "ridges",
        "direction_rad": angle,
        "s_reference_nm": list(centre),
        "ridge_centres_s_nm": ridges[visible].tolist(),
        "edges_s_nm": edges[np.repeat(visible, 2)].tolist(),
        "edge_sigma_nm": sigma,
        "row_period_nm": pitch / abs(math.cos(angle)) if abs(math.cos(angle)) > 1e-12 else None,
    }
    return Layout(field=fld, origin_nm=origin, extrema=(), features=features)


#: the generator (:data:`~spm_scan.sample.synthetic.GENERATORS` ``["calibration_grating"]``)
CALIBRATION_GRATING = Generator(
    name="calibration_grating", params=CalibrationGratingParams, layout=_grating_layout
)


def calibration_grating(**params: Any) -> SyntheticSample:
    """A square calibration grating (ridges and trenches) with Gaussian-blurred edges.

    Along ``s`` (the distance from the image centre in direction ``angle_rad``) ridges of
    width ``duty * pitch_nm`` and height ``depth_nm`` above the trench floor (0 nm) are
    centred at ``s = k * pitch_nm``, so a ridge runs through the image centre; every edge
    is a step blurred by a Gaussian whose 10-90 % rise distance is ``edge_nm``.  With
    ``angle_rad = 0`` the ridges run along y and a row crosses them at ``pitch_nm``.

    Parameters
    ----------
    **params
        The fields of :class:`CalibrationGratingParams` (their defaults and meaning are there).

    Returns
    -------
    SyntheticSample
        ``extrema`` is empty: a ridge's crest is a line of maxima (the Hessian is singular
        along it), not an isolated extremum.  ``metadata["features"]`` gives the ridge
        centres and edges along ``s`` (nm) and the direction.
    """
    return CALIBRATION_GRATING(**params)


# --------------------------------------------------------------------------------------
# terraces
# --------------------------------------------------------------------------------------
def _terrace_span(
    n: int, px: float, angle: float, n_steps: int
) -> tuple[tuple[float, float, float, float], float, float]:
    """Pixel-centre bounds, half their extent along ``angle`` and the nominal terrace width, nm."""
    bounds = _centre_bounds(n, px, (0.0, 0.0))
    half = _s_span(bounds, angle)
    return bounds, half, 2 * half / (n_steps + 1)


@_shared_doc
@dataclass(frozen=True, kw_only=True)
class TerracesParams:
    """Parameters of :func:`terraces`, {validated}

    Attributes
    ----------
    {image}
    step_nm : float
        Height of one step, nm.
    n_steps : int
        Number of steps (>= 1).
    edge_nm : float
        10-90 % width of an edge, nm; at most ``W / 4`` so that terraces are flat.
    angle_rad : float
        Step-up direction (normal to the edges) from +x toward +y, rad.
    {noise_nm}
    seed : int
        Seed of the jitter and of the noise.
    """

    n_px: int = 256
    pixel_size_nm: float = 10.0
    step_nm: float = 0.3
    n_steps: int = 5
    edge_nm: float = 20.0
    angle_rad: float = 0.3
    noise_nm: float = 0.02
    seed: int = 0

    def __post_init__(self) -> None:
        n, px = _image(self.n_px, self.pixel_size_nm)
        step = _real("step_nm", self.step_nm, low=0.0, low_open=True)
        n_st = _int("n_steps", self.n_steps, minimum=1)
        edge = _real("edge_nm", self.edge_nm, low=0.0, low_open=True)
        angle = _real("angle_rad", self.angle_rad)
        noise = _noise(self.noise_nm)
        seed = _seed(self.seed)
        _, half, width = _terrace_span(n, px, angle, n_st)
        if edge > 0.25 * width:
            raise ConfigError(
                f"edge_nm: expected <= a quarter of the nominal terrace width = {0.25 * width:g} "
                f"nm (n_steps={n_st} across {2 * half:g} nm), got {self.edge_nm!r}"
            )
        _set(
            self,
            n_px=n,
            pixel_size_nm=px,
            step_nm=step,
            n_steps=n_st,
            edge_nm=edge,
            angle_rad=angle,
            noise_nm=noise,
            seed=seed,
        )


def _terraces_layout(p: TerracesParams, rng: np.random.Generator | None) -> Layout:
    assert rng is not None  # a seeded generator
    step, n_st, edge, angle = p.step_nm, p.n_steps, p.edge_nm, p.angle_rad
    origin = (0.0, 0.0)
    bounds, half, width = _terrace_span(p.n_px, p.pixel_size_nm, angle, n_st)
    centre = (0.5 * (bounds[0] + bounds[1]), 0.5 * (bounds[2] + bounds[3]))
    edges = -half + width * np.arange(1, n_st + 1) + rng.uniform(-0.25, 0.25, n_st) * width
    sigma = edge / EDGE_10_90_PER_SIGMA
    fld = EdgeProfileField(
        angle_rad=angle,
        reference_nm=centre,
        edges_nm=edges,
        steps_nm=np.full(n_st, step),
        edge_sigma_nm=sigma,
        bounds_nm=bounds,
        description=f"{n_st} steps of {step:g} nm",
    )
    features = {
        "type": "steps",
        "direction_rad": angle,
        "s_reference_nm": list(centre),
        "edges_s_nm": edges.tolist(),
        "terrace_levels_nm": (step * np.arange(n_st + 1)).tolist(),
        "edge_sigma_nm": sigma,
    }
    return Layout(field=fld, origin_nm=origin, extrema=(), features=features)


#: the generator (:data:`~spm_scan.sample.synthetic.GENERATORS` ``["terraces"]``)
TERRACES = Generator(name="terraces", params=TerracesParams, layout=_terraces_layout)


def terraces(**params: Any) -> SyntheticSample:
    """A staircase of straight atomic steps (a vicinal surface).

    ``n_steps`` step edges cross the image normal to direction ``angle_rad``; going along
    it the height rises by ``step_nm`` at each edge, from 0 nm on the first terrace to
    ``n_steps * step_nm`` on the last.  Edges are spread evenly over the image's extent
    along that direction (``n_steps + 1`` terraces of equal nominal width ``W``) and each is
    moved by a seeded uniform jitter of up to ``W / 4``; every edge is blurred by a Gaussian
    whose 10-90 % rise distance is ``edge_nm``.

    Parameters
    ----------
    **params
        The fields of :class:`TerracesParams` (their defaults and meaning are there).

    Returns
    -------
    SyntheticSample
        ``extrema`` is empty (terraces have no isolated extrema); ``metadata["features"]``
        gives the edge positions along the step-up direction (nm, from the image centre)
        and the terrace levels (nm).
    """
    return TERRACES(**params)
