"""The offline batch path: one log through the same core objects the nodes wrap.

Each stage is fed one event at a time, in the order the graph applies them, and every value
makes the same round trip it makes through a message (`core.fusion.events`,
`ipin_loc_msgs_py.pose_layout`), so `run --batch` and the streaming graph write the same
EST.csv.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

from ipin_loc_msgs_py.frame import LocalFrame

from ipin_loc_nodes.core.fusion.config import FusionConfig
from ipin_loc_nodes.core.fusion.events import odom_event, pressure_event, wifi_event_of_fix
from ipin_loc_nodes.core.fusion.filter import PoseFilter, fuse_events
from ipin_loc_nodes.core.fusion.heading_map import HeadingMap
from ipin_loc_nodes.core.pdr.heading import HeadingConfig
from ipin_loc_nodes.core.pdr.integrator import PdrIntegrator
from ipin_loc_nodes.core.pdr.weinberg import WeinbergPdr
from ipin_loc_nodes.core.projection import PathProjector
from ipin_loc_nodes.core.types import MapPose, OdomPose, PdrStep, WifiFix
from ipin_loc_nodes.core.windows import ImuWindow, WindowConfig, windows_from_streams
from ipin_loc_nodes.data.estimates import Estimates
from ipin_loc_nodes.data.getsensordata import SensorLog
from ipin_loc_nodes.data.landmarks import first_landmark_pose
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.data.sensor_streams import imu_stream, mag_stream, pressure_stream

PDR_KINDS = ('deep', 'weinberg')
WIFI_KINDS = ('vae', 'knn')


@dataclass
class Localizer:
    """The trained parts of one pipeline configuration. Factories make fresh per-log state."""

    frame: LocalFrame
    window: WindowConfig
    make_pdr: Callable[[], Callable[[ImuWindow], PdrStep]]
    make_integrator: Callable[[], PdrIntegrator]
    make_wifi: Callable[[], Callable] | None  # () -> locate(scan) -> WifiFix
    fusion: FusionConfig
    make_projector: Callable[[], PathProjector] | None
    name: str = 'pipeline'
    heading_map: HeadingMap | None = None  # the PDR's heading error by position (read-only)

    @classmethod
    def from_model(cls, model: Model, pdr: str = 'deep', wifi: str | None = 'vae',
                   projection: bool = True, heading: HeadingConfig | None = None) -> Localizer:
        """heading: the PDR's phone heading settings instead of the model's (ablation)."""
        return cls(
            frame=model.frame,
            window=model.window,
            make_pdr=_pdr_factory(model, pdr, heading),
            make_integrator=model.integrator,
            make_wifi=_wifi_factory(model, wifi) if wifi else None,
            fusion=model.fusion,
            make_projector=model.path_projector if projection else None,
            name=f'{pdr} PDR + {wifi or "no"} WiFi{" + projection" if projection else ""}',
            heading_map=model.heading_map(pdr),
        )


def _pdr_factory(model: Model, kind: str, heading: HeadingConfig | None = None
                 ) -> Callable[[], Callable[[ImuWindow], PdrStep]]:
    if kind == 'deep':
        # Deferred on purpose: torch loads only where the deep PDR runs.
        from ipin_loc_nodes.core.pdr.predictor import StreamingDeepPdr

        predictor = model.deep_pdr()  # stateless: one instance serves every log
        return lambda: StreamingDeepPdr(predictor, heading).step  # the log's own tracker
    if kind == 'weinberg':
        config = model.weinberg_config()
        if heading is not None:
            config = replace(config, heading=heading)
        return lambda: WeinbergPdr(config).step
    raise ValueError(f'unknown PDR kind {kind!r} (choose from {PDR_KINDS})')


def _wifi_factory(model: Model, kind: str) -> Callable[[], Callable]:
    if kind == 'vae':
        locator = model.vae_locator()
    elif kind == 'knn':
        locator = model.knn_locator()
    else:
        raise ValueError(f'unknown WiFi kind {kind!r} (choose from {WIFI_KINDS})')
    return lambda: locator.locate


@dataclass
class BatchResult:
    """Every stage of one log. pdr: dead reckoning placed at the initial pose (map frame)."""

    log: SensorLog
    odom: list[OdomPose] = field(default_factory=list)
    wifi: list[WifiFix] = field(default_factory=list)
    fused: list[MapPose] = field(default_factory=list)
    estimates: Estimates | None = None  # the EST.csv rows (projected, or fused without it)
    t0: float = 0.0
    xy0: tuple[float, float] = (0.0, 0.0)
    floor0: int = 0


def run_batch(loc: Localizer, log: SensorLog,
              windows: list[ImuWindow] | None = None) -> BatchResult:
    """The whole pipeline offline on one log; only its first POSI line is used. `windows`:
    the log's windows for loc.window if already computed (they depend on nothing else)."""
    t0, x0, y0, floor0 = first_landmark_pose(log, loc.frame)
    res = BatchResult(log=log, t0=t0, xy0=(x0, y0), floor0=floor0)
    step = loc.make_pdr()
    integrator = loc.make_integrator()
    if windows is None:
        windows = windows_from_streams(imu_stream(log), mag_stream(log), loc.window)
    for w in windows:
        res.odom.append(integrator.step(w.t_end, step(w)))
    events: list = [odom_event(p) for p in res.odom]
    if loc.make_wifi is not None:
        locate = loc.make_wifi()
        res.wifi = [locate(scan) for scan in log.wifi]
        events += [wifi_event_of_fix(f, loc.frame.floor_height_m) for f in res.wifi]
    pres = pressure_stream(log)
    events += [pressure_event(t, p, loc.fusion) for t, p in zip(pres.t, pres.pascal)]
    paths = loc.make_projector() if loc.make_projector is not None else None
    res.fused = fuse_events(PoseFilter(loc.fusion, t0, x0, y0, floor0, paths=paths,
                                       heading_map=loc.heading_map), events)
    final = res.fused
    if loc.make_projector is not None:
        projector = loc.make_projector()
        final = [projector.project_pose(pose) for pose in res.fused]
    res.estimates = Estimates.from_poses(final, loc.frame)
    return res
