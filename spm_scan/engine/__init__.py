"""The engine: planners on one compiled seam (kernel.py), the runners (run_scan, the batch
engine) and the documents they hand their sinks; it sees only the instrument's readings."""
