"""Build a ready :class:`~instruments.stage.Stage` from configuration.

``StageConfig(kind="direct")`` gives the in-process plant; ``kind="can"`` a
:class:`~instruments.can.CanStage` on any python-can bus.  With the ``virtual`` interface
(or ``embedded_node=True``) a :class:`~instruments.node.SimulatedStageNode` carrying the
sample is started on the same bus in a thread; otherwise the node is external (another
process, e.g. ``spm-scan stage-sim``, or real hardware) and carries its own sample.

Stage plug-ins
--------------
Any other ``kind`` names a stage registered by an installed package under the entry-point
group ``spm_scan.stages`` (:data:`ENTRY_POINT_GROUP`), e.g. in its ``pyproject.toml``::

    [project.entry-points."spm_scan.stages"]
    toy = "toy_stage:open_toy_stage"

The entry point is loaded only when that stage is opened (:func:`load_stage_plugin`).  It is a
callable taking a :class:`StageRequest` (the sample if this process has one, the plant, the
control period, seed, start and the ``--stage-option`` values) and returning either a context
manager that yields a ready :class:`~instruments.stage.Stage` and tears it down on exit, or
a ready stage (then parked, and closed if it has ``close()``, after the run).  The same
callable is what :func:`spm_scan.testing.check_stage` holds to the stage contract
(docs/own_stage.md).
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Callable, Iterator, Mapping
from contextlib import AbstractContextManager, ExitStack, contextmanager
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from instruments.direct import DirectStage
from instruments.faults import BusFaults
from instruments.sim import PlantConfig
from instruments.stage import Stage
from spm_scan.base.errors import ConfigError, InstrumentError, SpmScanError, check_positive
from spm_scan.sample.surface import Surface

__all__ = [
    "ENTRY_POINT_GROUP",
    "STAGE_KINDS",
    "StageConfig",
    "StageRequest",
    "fit_travel",
    "load_stage_plugin",
    "open_stage",
    "stage_from",
    "stage_plugins",
]

#: the stages built in; any other kind is a plug-in (:data:`ENTRY_POINT_GROUP`)
STAGE_KINDS = ("direct", "can")
#: the entry-point group stage plug-ins register under
ENTRY_POINT_GROUP = "spm_scan.stages"
MODES = ("lockstep", "realtime")
MAX_TIMEOUT_S = 3600.0
"""The longest deadline per step and wait before a resend (``--can-timeout-s``,
``--can-retry-s``): 10^300 overflowed the clock (exit 1)."""
MAX_RETRIES = 1000
"""The most resends of one set-point (``--can-retries``): 10^9 flooded the bus."""


def stage_plugins() -> dict[str, metadata.EntryPoint]:
    """The stage plug-ins installed: name -> entry point (not loaded).

    A name shadowing a built-in stage (``direct``, ``can``) is left out: the built-in wins.
    """
    found: dict[str, metadata.EntryPoint] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in STAGE_KINDS:
            found.setdefault(ep.name, ep)
    return found


def check_stage_kind(kind: Any) -> str:
    """``kind`` if it is a built-in stage or an installed plug-in; ConfigError else."""
    if isinstance(kind, str) and (kind in STAGE_KINDS or kind in stage_plugins()):
        return kind
    plugins = sorted(stage_plugins())
    known = ", ".join([*STAGE_KINDS, *plugins])
    raise ConfigError(
        f"stage: expected one of {known} (plug-ins register under the entry-point group "
        f"{ENTRY_POINT_GROUP!r}, docs/own_stage.md), got {kind!r}"
    )


@dataclass(frozen=True, kw_only=True)
class StageRequest:
    """What a stage plug-in is handed to build a stage (and what the contract test hands it).

    Attributes
    ----------
    surface : Surface or None
        The sample, when this process has one (a simulator uses it; hardware carries its own
        sample and ignores it).
    plant : PlantConfig
        The simulated plant asked for (``--plant``; a simulator may use it).
    dt_s : float
        Control period, s: the stage's ``dt_s`` must be this.
    seed : int or None
        Noise seed.
    start_nm : (float, float)
        Where the run starts (a simulator starts its stage there).
    options : dict
        The plug-in's own settings (``--stage-option KEY=VALUE``), strings.
    """

    surface: Surface | None = None
    plant: PlantConfig = field(default_factory=PlantConfig)
    dt_s: float = 1e-3
    seed: int | None = 0
    start_nm: tuple[float, float] = (0.0, 0.0)
    options: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_positive("dt_s", self.dt_s)
        if len(self.start_nm) != 2 or not all(
            isinstance(v, int | float) and math.isfinite(v) for v in self.start_nm
        ):
            raise ConfigError(f"start_nm: expected two finite numbers, got {self.start_nm!r}")
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in self.options.items()):
            raise ConfigError(f"options: expected string keys and values, got {self.options!r}")


#: what a plug-in's entry point is: StageRequest -> a context manager yielding a Stage, or a Stage
StageOpener = Callable[[StageRequest], "AbstractContextManager[Stage] | Stage"]


def load_stage_plugin(kind: str) -> StageOpener:
    """The callable a plug-in registered as ``kind`` (loaded now, once per call).

    Raises
    ------
    ConfigError
        No such plug-in, or its entry point fails to load or is not callable (one line naming
        the entry point and the error).
    """
    ep = stage_plugins().get(kind)
    if ep is None:
        check_stage_kind(kind)  # raises, listing what is installed
        raise ConfigError(f"stage {kind!r}: not a plug-in")  # a built-in kind
    try:
        opener = ep.load()
    except Exception as exc:  # a broken plug-in is the user's configuration, said in one line
        raise ConfigError(
            f"stage {kind!r}: cannot load its entry point {ep.value!r} "
            f"({type(exc).__name__}: {exc})"
        ) from exc
    if not callable(opener):
        raise ConfigError(f"stage {kind!r}: entry point {ep.value!r} is not callable")
    return opener


@dataclass(frozen=True, kw_only=True)
class StageConfig:
    """Which stage to drive and how to reach it.

    Attributes
    ----------
    kind : str
        ``direct`` (in-process plant), ``can`` (a node over a python-can bus) or the name of
        an installed stage plug-in (:func:`stage_plugins`).
    plant : PlantConfig
        Physics of the simulated stage (direct, or an embedded node).
    interface : str
        python-can interface (``virtual``, ``socketcand``, ``socketcan``, any other).
    channel : str or None
        Bus channel (``vcan0``, a virtual channel name); default for ``virtual``: a fresh
        unique name, for ``socketcand``: ``vcan0``.
    bus_config : dict
        Extra keyword arguments for ``can.Bus`` (``host``/``port`` for socketcand).
    node_id : int
        The stage node's id.
    embedded_node : bool or None
        Run the simulated node in this process; None: only for ``virtual``.
    mode : str
        Node timing: ``lockstep`` (one period per set-point) or ``realtime``.
    timeout_s : float
        Driver deadline per step / command, s.
    retries : int
        Driver resends of a set-point or command whose answer is missing.
    retry_s : float or None
        Driver wait before a resend, s (None: ``timeout_s / (retries + 1)``).
    node_faults : BusFaults or None
        Faults injected by an embedded node (tests, demos); None: a healthy node.
    can_log : str or None
        python-can log of all traffic (``.asc``, ``.blf``, ``.log``).
    bus_source : str or None
        Where ``interface`` and ``channel`` came from (the command line, ``CAN_INTERFACE``,
        ``~/.canrc`` ...: :func:`instruments.busconfig.resolve_bus`); None: given in code.
    stage_options : dict
        A plug-in stage's own settings (:attr:`StageRequest.options`).
    sources : dict
        Where each setting came from, by field (``bus_config.KEY`` for a key of the bus's
        config, ``stage_options.KEY`` for a plug-in's): a command-line flag (``--stage``,
        ``--can-channel``), ``FILE: key`` of a stage config file (``lab.toml: node.id``),
        python-can's ``CAN_INTERFACE`` or ``~/.canrc``, or ``default``; empty when the stage
        is given in code.  Recorded with it (``/entry/instrument/stage_config``).
    """

    kind: str = "direct"
    plant: PlantConfig = field(default_factory=PlantConfig)
    interface: str = "virtual"
    channel: str | None = None
    bus_config: dict[str, Any] = field(default_factory=dict)
    node_id: int = 1
    embedded_node: bool | None = None
    mode: str = "lockstep"
    timeout_s: float = 0.5
    retries: int = 3
    retry_s: float | None = None
    node_faults: BusFaults | None = None
    can_log: str | None = None
    bus_source: str | None = None
    stage_options: dict[str, str] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_stage_kind(self.kind)
        if self.mode not in MODES:
            raise ConfigError(f"mode: expected one of {', '.join(MODES)}, got {self.mode!r}")
        if not isinstance(self.node_id, int) or not 1 <= self.node_id <= 127:
            raise ConfigError(f"node_id: expected an integer 1..127, got {self.node_id!r}")
        if not isinstance(self.bus_config, dict):
            raise ConfigError(f"can_config: expected a JSON object, got {self.bus_config!r}")
        if not check_positive("timeout_s", self.timeout_s) <= MAX_TIMEOUT_S:
            raise ConfigError(
                f"timeout_s: expected at most {MAX_TIMEOUT_S:g} s per step, got {self.timeout_s!r}"
            )
        r = self.retries
        if isinstance(r, bool) or not isinstance(r, int) or not 0 <= r <= MAX_RETRIES:
            raise ConfigError(f"retries: expected an integer in [0, {MAX_RETRIES}], got {r!r}")
        if (
            self.retry_s is not None
            and not check_positive("retry_s", self.retry_s) <= MAX_TIMEOUT_S
        ):
            raise ConfigError(
                f"retry_s: expected at most {MAX_TIMEOUT_S:g} s, got {self.retry_s!r}"
            )
        if not isinstance(self.stage_options, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in self.stage_options.items()
        ):
            raise ConfigError(
                f"stage_options: expected string keys and values, got {self.stage_options!r}"
            )
        if self.can_log is not None and self.kind != "can":
            raise ConfigError(
                f"can_log: there is no CAN traffic to log on the {self.kind} stage "
                "(--can-log needs --stage can)"
            )
        if not isinstance(self.sources, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in self.sources.items()
        ):
            raise ConfigError(f"sources: expected string keys and values, got {self.sources!r}")
        if self.node_faults is not None and not isinstance(self.node_faults, BusFaults):
            raise ConfigError(
                f"node_faults: expected a BusFaults or None, got {self.node_faults!r}"
            )

    @property
    def embedded(self) -> bool:
        """True when the simulated node runs in this process."""
        if self.kind != "can":
            return False
        return (
            self.interface == "virtual" if self.embedded_node is None else bool(self.embedded_node)
        )

    def resolved_channel(self) -> str | None:
        if self.channel is not None:
            return self.channel
        if self.interface == "virtual":
            return f"spm-scan-{uuid.uuid4().hex[:12]}"
        if self.interface in ("socketcand", "socketcan"):
            return "vcan0"
        return None


def fit_travel(plant: PlantConfig, bounds_nm: tuple[float, float, float, float]) -> PlantConfig:
    """The plant with its travel window moved, if needed, so that the sample lies inside it.

    A simulated sample can sit anywhere in its file's coordinates (Nanonis frames are
    centred on the origin); a real sample is mounted inside the stage's travel.  The window
    keeps its width (and the plant its scanner class, :attr:`PlantConfig.scanner`): a sample
    inside the travel stays where it is; one outside it is centred in the window, both axes
    alike when the sample's x and y spans fit one window together, else the y window moved
    by a whole number of DAC steps onto the y span (``travel_y_nm``).  A sample wider
    than the travel is an error (``--plant auto`` picks a class whose travel fits:
    :func:`instruments.sim.scanner_for`).
    """
    from dataclasses import replace

    x0, x1, y0, y1 = bounds_nm
    lo, hi = plant.travel_min_nm, plant.travel_max_nm
    ylo, yhi = plant.y_travel_nm
    if lo <= x0 and x1 <= hi and ylo <= y0 and y1 <= yhi:
        return plant
    width = hi - lo
    if max(x1 - x0, y1 - y0) > width:
        name = f" {plant.scanner}" if plant.scanner else ""
        raise ConfigError(
            f"plant{name}: the sample spans {max(x1 - x0, y1 - y0):.6g} nm, more than the stage "
            f"travel ({width:.6g} nm); use a larger scanner class or --plant auto"
        )
    if max(x1, y1) - min(x0, y0) <= width:  # one window holds both spans
        centre = 0.5 * (min(x0, y0) + max(x1, y1))
        return replace(
            plant,
            travel_min_nm=centre - 0.5 * width,
            travel_max_nm=centre + 0.5 * width,
            travel_y_nm=None,
        )
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    shift = cy - cx
    lsb = plant.dac_lsb_nm
    if lsb > 0:  # the y axis on the x axis's DAC grid
        shift = round(shift / lsb) * lsb
    xlo = cx - 0.5 * width
    return replace(
        plant,
        travel_min_nm=xlo,
        travel_max_nm=xlo + width,
        travel_y_nm=(xlo + shift, xlo + shift + width),
    )


@contextmanager
def open_stage(
    config: StageConfig,
    *,
    surface: Surface | None,
    dt_s: float,
    seed: int | None,
    start_nm: tuple[float, float],
) -> Iterator[Stage]:
    """Yield a ready stage (enabled, for CAN); close the bus and stop an embedded node after.

    Parameters
    ----------
    config : StageConfig
        What to build.
    surface : Surface or None
        The sample (needed by the direct stage and an embedded node).
    dt_s : float
        Control period.
    seed : int or None
        Noise seed of the simulated plant.
    start_nm : (float, float)
        Initial stage position of the simulated plant.
    """
    if config.kind == "direct" or config.embedded:
        if surface is None:
            raise ConfigError("SAMPLE: the direct stage and an embedded node need a sample file")
    plant = fit_travel(config.plant, surface.bounds_nm) if surface is not None else config.plant
    if config.kind == "direct":
        assert surface is not None
        yield DirectStage(surface, dt_s=dt_s, config=plant, seed=seed, start_nm=start_nm)
        return
    if config.kind != "can":
        request = StageRequest(
            surface=surface,
            plant=plant,
            dt_s=dt_s,
            seed=seed,
            start_nm=start_nm,
            options=dict(config.stage_options),
        )
        with plugin_stage(config.kind, request) as plugged:
            yield plugged
        return
    from instruments.bus import open_bus
    from instruments.can import CanStage
    from instruments.node import SimulatedStageNode

    channel = config.resolved_channel()
    node = None
    node_bus = None
    bus = open_bus(config.interface, channel, config.bus_config)
    stage: CanStage | None = None
    try:
        if config.embedded:
            assert surface is not None
            node_bus = open_bus(config.interface, channel, config.bus_config)
            node = SimulatedStageNode(
                node_bus,
                surface,
                node_id=config.node_id,
                dt_s=dt_s,
                plant=plant,
                seed=seed,
                mode=config.mode,
                start_nm=start_nm,
                faults=config.node_faults,
            ).start()
        stage = CanStage(
            bus,
            node_id=config.node_id,
            dt_s=dt_s,
            timeout_s=config.timeout_s,
            retries=config.retries,
            retry_s=config.retry_s,
            can_log=Path(config.can_log) if config.can_log else None,
        )
        stage.enable(config.mode)
        yield stage
    finally:
        if stage is not None:
            stage.close()
        if node is not None:
            node.stop()
        if node_bus is not None:
            node_bus.shutdown()
        bus.shutdown()


@contextmanager
def plugin_stage(kind: str, request: StageRequest) -> Iterator[Stage]:
    """The stage of the plug-in ``kind`` for ``request`` (:func:`stage_from`)."""
    with stage_from(load_stage_plugin(kind), request, name=f"stage {kind!r}") as stage:
        yield stage


@contextmanager
def stage_from(opener: StageOpener, request: StageRequest, *, name: str) -> Iterator[Stage]:
    """The stage ``opener(request)`` gives: opened, checked, torn down after.

    ``opener`` returns a context manager (entered here, exited after the run; a stage that is
    its own context manager counts as one) or a ready stage (parked, and closed if it has
    ``close()``, after the run).  What it yields must be a :class:`~instruments.stage.Stage`
    whose ``dt_s`` is the request's (ConfigError naming ``name`` otherwise).  An exception
    while opening that is not the project's own becomes one :class:`InstrumentError` naming
    ``name``; once open, the stage raises what it raises (``InstrumentError`` and its kinds
    stop a scan safely, in one line).
    """
    with ExitStack() as stack:
        try:
            opened = opener(request)
            if hasattr(opened, "__enter__") and hasattr(opened, "__exit__"):
                stage = stack.enter_context(opened)  # type: ignore[arg-type]
            else:
                stage = stack.enter_context(_owned(opened))
        except SpmScanError:
            raise
        except Exception as exc:  # the stage's own failure to open: one line naming it
            raise InstrumentError(f"{name}: cannot open ({type(exc).__name__}: {exc})") from exc
        if not isinstance(stage, Stage):
            raise ConfigError(
                f"{name}: gave {type(stage).__name__}, not a Stage "
                "(dt_s, step, park, describe: instruments.stage.Stage)"
            )
        if stage.dt_s != request.dt_s:
            raise ConfigError(
                f"{name}: its dt_s is {stage.dt_s!r} s, the run asked for {request.dt_s!r} s"
            )
        yield stage


@contextmanager
def _owned(stage: Any) -> Iterator[Any]:
    try:
        yield stage
    finally:
        if isinstance(stage, Stage):
            stage.park()
            close = getattr(stage, "close", None)  # optional
            if callable(close):
                close()
