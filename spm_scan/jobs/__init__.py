"""Jobs: one pipeline each (scan, raster, track, contour, compare, sweep, reconstruct).

A job takes a prepared sample and a configuration, builds the stage and the planner, runs the
engine and hands its results to records; it returns results, it does not print.

Room's rule (``.importlinter``): above records and the engine, below reports and the CLI;
may import every room below it (the instrument's factory builds the stage).  No HDF5 by hand
(records write the files).
"""
