"""Records: the HDF5 files of scans, maps, sweeps and reports, written crash-safe and read back.

The SWMR scan writer and reader, NeXus layout, bounded opens of untrusted files, recovery of
an interrupted file, atomic writes.

Room's rule (``.importlinter``): the one room that imports h5py (the reports' files too:
:mod:`~spm_scan.records.report`); above the engine (it records what the engine produces),
below the jobs.  It writes what it is given and reads what is there: no scanning, no
analysis.
"""
