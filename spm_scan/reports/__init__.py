"""Reports: figures and tables made from jobs' results and records.

Room's rule (``.importlinter``): above the jobs, below the studies (:mod:`spm_scan.studies`);
may import every room below it; report writing may touch HDF5 (with records, the only rooms
that do).  No argument parsing: the CLI calls in.
"""
