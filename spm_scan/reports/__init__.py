"""Reports: figures and tables made from jobs' results and records.

Room's rule (``.importlinter``): above the jobs, below the studies (:mod:`spm_scan.studies`);
may import every room below it.  No HDF5 by hand: a report decides what its file holds and
:mod:`spm_scan.records` (the one room that imports h5py) writes and reads it
(:mod:`spm_scan.records.report`).  No argument parsing: the CLI calls in.
"""
