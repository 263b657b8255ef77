"""Records: the HDF5 files of scans, maps and sweeps, written crash-safe and read back.

The SWMR scan writer and reader, NeXus layout, bounded opens of untrusted files, recovery of
an interrupted file, atomic writes.

Room's rule (``.importlinter``): the one room (with report writing) that imports h5py; above
the engine (it records what the engine produces), below the jobs.  It writes what it is
given and reads what is there: no scanning, no analysis.
"""
