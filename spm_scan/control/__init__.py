"""The laws: the reactive steering law, isoline following, the probe's test, gain design.

Pure, small functions and frozen configurations over numbers the instrument reports: what
the controller decides from a reading, never how the reading was made.

Room's rule (``.importlinter``): a sibling of :mod:`instruments` and :mod:`reconstruction`
(none imports another); imports only :mod:`spm_scan.sample` and :mod:`spm_scan.base`, and of
the sample not the ground truth (:mod:`spm_scan.sample.truth`, :mod:`spm_scan.sample.synthetic`):
the laws never see the plant, the node, the bus or the truth.  No HDF5.
"""
