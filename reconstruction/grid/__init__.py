"""Scattered height samples -> a regular height map with a validity mask.

A non-raster scan leaves height samples ``z_nm`` at scattered measured positions
``(x_nm, y_nm)``: dense along curved tracks (climbs, orbits around extrema), empty between them.
:func:`reconstruct` rebuilds the map on a :class:`GridSpec` and says, per pixel, whether the
value is supported by data (``valid_mask``); outside it the image holds NaN.  Pixel ``(i, j)``
has its centre at ``x = x0 + (j + 0.5) px``, ``y = y0 + (i + 0.5) px``
(:func:`spm_scan.base.units.pixel_to_xy`).

Methods (:data:`METHODS`; each is also a function ``reconstruct_<method>``, in a private module
of its own: ``_nearest``, ``_triangulation`` (``linear``, ``cubic``), ``_rbf``, ``_biharmonic``,
``_kriging``; what they share is in ``_gridspec``, ``_samples`` and ``_blocks``):

``nearest``, ``linear``, ``cubic``
    scipy's ``griddata`` interpolators (nearest sample; piecewise linear and Clough-Tocher
    cubic on the Delaunay triangulation).  Valid: inside the samples' convex hull *and* within
    ``max_gap_nm`` of a sample.
``rbf``
    Local thin-plate spline with a degree-1 polynomial (the system of
    ``scipy.interpolate.RBFInterpolator(kernel="thin_plate_spline", degree=1)``) on the
    ``neighbors`` nearest samples (after merging the samples of each pixel), with optional
    ``smoothing``.  scipy's per-pixel ``neighbors=`` mode costs ~70 us per pixel (18 s for
    512 x 512) and fails on straight tracks (singular systems); here pixels are grouped
    in quadtree blocks small enough that a block's neighbourhood contains every pixel's own
    near samples (block half-diagonal <= half the neighbourhood radius), and the blocks'
    systems are solved in batched LAPACK calls.  With all samples in one neighbourhood the
    result equals ``RBFInterpolator`` to rounding (tested).
``biharmonic``
    Samples binned per pixel (mean), empty pixels filled by
    ``skimage.restoration.inpaint_biharmonic``.  Valid: within ``max_gap_nm`` of a sample.
    Its sparse LU solve dominates: about 2 x the time of ``linear`` at 1e5 samples / 512^2.
``kriging``
    Gaussian-process regression: simple kriging of the residuals from the least-squares
    plane, with a Gaussian, Matern 5/2 or Matern 3/2 covariance whose variance, length scale
    and noise are fitted by maximum likelihood on a subsample of 300 (:func:`fit_kriging`;
    ``kernel="auto"`` keeps the family of highest likelihood).  It scales to 1e5 samples by
    merging samples into cells of ``length_scale / 12`` (mean position and height; the
    cell's noise variance is divided by its count, and the error of the merge, from the
    kernel's expansion at 0, is added to it) and by local neighbourhoods: the 128 nearest
    cells of each quadtree block of pixels.  It can return the posterior standard deviation
    (:func:`reconstruct_kriging` with ``return_std=True``).

Why kriging is the method for tracks.  The other methods have a fixed notion of smoothness
and none of noise: ``linear``/``cubic`` stretch long thin Delaunay triangles between tracks
and Clough-Tocher's gradient estimates amplify noise; ``rbf``'s 50 nearest samples come from
one stretch of the nearest track (a nearly 1-D neighbourhood, extrapolated sideways);
``biharmonic`` first snaps samples to pixel centres; and all of them reproduce the noise.
Kriging estimates from the data how far heights stay correlated and how much of the scatter
is noise, weights every sample accordingly (averaging the noise along a track) and reverts to
the trend where the data say nothing.  Measured with ``python
benchmarks/bench_reconstruction.py --accuracy``: three scenes of 12 Gaussian bumps (sd 13-31
nm, +-5 nm) on a tilt, 128 x 128 px of 1 nm, each sampled every 0.25 nm along 2 spirals, 3
circles and 3 lines (4,204 samples on average), noise sd 0.05 nm; mean RMSE in nm against the
true surface over the pixels valid for every method:

==================  ==============  ===============
method              max_gap 3 px    max_gap 12 px
==================  ==============  ===============
nearest             0.156           0.385
linear              0.104           0.227
cubic               0.257           0.626
rbf                 0.041           0.121
biharmonic          0.083           0.163
kriging (auto)      0.0098          0.030
kriging (Matern52)  0.014           0.030
constant baseline   2.51            2.66
==================  ==============  ===============

(28 % and 50 % of the pixels are valid.)  ``auto`` picks the Gaussian kernel here, the shape
of the bumps; forced to Matern 5/2, a prior that does not match, kriging is as good at 12 px.
Without noise the margin narrows but stays: on the tracks of
``tests/reconstruction/test_grid.py`` (max_gap 8 px, 53 % valid) kriging scores 0.047 nm
against 0.120 for the best other method (cubic; rbf 0.121), and 0.035 against 0.120 with
noise sd 0.02 nm.

The valid mask.  "Within ``max_gap_nm`` of a sample" (default 3 px) is the same rule for
every method (the triangulation methods also need the convex hull), so methods are compared
on nearly the same pixels.  For tracks the right value is a
property of the scan, not of the method: the midline between two tracks ``g`` apart is valid
only if ``max_gap_nm >= g / 2``, and the centre of an orbit of radius ``r`` (often the very
extremum the scan was after) only if ``max_gap_nm >= r``.  Pass a value fitted to the scan's
geometry when comparing scans, and report coverage (:func:`reconstruction.metrics.coverage`).
"""

# The public face, as scikit-image's subpackages: the names are declared in __init__.pyi
# (what type checkers read) and each private module is imported on first use.
import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
