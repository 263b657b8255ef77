"""The instrument: the simulated plant, the CAN protocol, the driver, the node, the hub.

:mod:`.stage` is the contract the engine drives (:class:`~instruments.stage.Stage`, readings);
:mod:`.sim` the plant, :mod:`.direct` its in-process stage; :mod:`.protocol` the CAN codec,
:mod:`.bus` and :mod:`.busconfig` the bus, :mod:`.can` the driver, :mod:`.node` the simulated
stage node, :mod:`.hub` and :mod:`.socketcand` a socketcand hub, :mod:`.faults` bus faults,
:mod:`.factory` builds a stage from its configuration.

Room's rule (``.importlinter``): a sibling of the laws and reconstruction; imports only
:mod:`spm_scan.sample` and :mod:`spm_scan.base`; the only room that imports python-can and
cantools.  The engine drives it through :mod:`.stage`; the contract forbids the engine and the
laws the plant, the node, the bus, the hub and the factory.  No HDF5, no argument parsing, no
printing (the CLI's ``stage-sim`` and ``can-hub`` call in).
"""

from spm_scan.base import kernel_cache

kernel_cache.configure()  # before any module here imports numba (spm_scan/base/kernel_cache.py)
