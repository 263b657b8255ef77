"""The sample: a topography, the continuous surface the probe reads, and its ground truth.

Readers of SPM files (:mod:`.readers`), the bundled datasets (:mod:`.registry`), levelling,
the compiled surface kernels (:mod:`.surface`), synthetic samples with exact extrema
(:mod:`.synthetic`), the truth used for evaluation (:mod:`.truth`).

Room's rule (``.importlinter``): imports only :mod:`spm_scan.base` below it; the laws, the
instrument and reconstruction import it, never the other way.  The ground truth
(:mod:`.truth`, :mod:`.synthetic`) is for evaluation: the laws and the engine may not import
it (the controller sees only readings).  No HDF5 here (records' job).
"""
