"""Studies: runs of many jobs and reports end to end (``batch``, ``demo``, ``paper``).

A study chooses the samples and configurations, runs the jobs, and has the reports write
what they found: :mod:`~spm_scan.studies.batch` (the comparison on many images, resumable),
:mod:`~spm_scan.studies.demo` (the one-command tour), :mod:`~spm_scan.studies.paper` (the
paper's figures reproduced).

Room's rule (``.importlinter``): above the reports, below the CLI; studies run jobs and
reports, and nothing below imports them.  No argument parsing (the CLI calls in) and no HDF5
by hand (files are written by the reports, through the records).
"""
