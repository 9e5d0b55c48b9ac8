"""The offline batch path: one log through the same core objects the nodes wrap.

Each stage is fed one event at a time, in the order the graph applies them, and every value
makes the same round trip it makes through a message (`core.transport`), so `run --batch`
and the streaming graph write the same EST.csv.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ipin_loc_msgs_py.local_frame import LocalFrame, quantize_seconds

from ipin_loc_nodes.core.deep_pdr import OdomPose, PdrIntegrator, PdrStep
from ipin_loc_nodes.core.estimates import Estimates
from ipin_loc_nodes.core.getsensordata import SensorLog
from ipin_loc_nodes.core.imu_windows import ImuWindow, WindowConfig, windows_from_streams
from ipin_loc_nodes.core.kalman_fusion import (FusedPose, FusionConfig, KalmanFusion,
                                               OdomEvent, WifiEvent, fuse_events, pressure_event)
from ipin_loc_nodes.core.landmarks import landmarks_of
from ipin_loc_nodes.core.model_bundle import Bundle, BundleError, Component
from ipin_loc_nodes.core.projection import PathProjector
from ipin_loc_nodes.core.sensor_streams import imu_stream, mag_stream, pressure_stream
from ipin_loc_nodes.core.transport import floor_of_z, floor_prob_round_trip, own_floor_probability
from ipin_loc_nodes.core.wifi_features import WifiFix

PDR_KINDS = ('deep', 'classic')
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

    @classmethod
    def from_bundle(cls, bundle: Bundle, pdr: str = 'deep', wifi: str | None = 'vae',
                    projection: bool = True) -> Localizer:
        return cls(
            frame=bundle.frame,
            window=window_config_of(bundle),
            make_pdr=pdr_factory(bundle, pdr),
            make_integrator=integrator_factory(bundle),
            make_wifi=wifi_factory(bundle, wifi) if wifi else None,
            fusion=fusion_config_of(bundle),
            make_projector=projector_factory(bundle) if projection else None,
            name=f'{pdr} PDR + {wifi or "no"} WiFi{" + projection" if projection else ""}',
        )


# --- loading the parts of a bundle (also used by the nodes) --------------------------------

def window_config_of(bundle: Bundle) -> WindowConfig:
    return WindowConfig(**bundle.manifest['window'])


def fusion_config_of(bundle: Bundle) -> FusionConfig:
    from ipin_loc_nodes.core.floor import FloorConfig

    d = dict(bundle.manifest.get('fusion', {}))
    floor = dict(d.pop('floor', {}))
    if 'floor_z' in floor:
        floor['floor_z'] = {int(k): float(v) for k, v in floor['floor_z'].items()}
    return FusionConfig(**d, floor=FloorConfig(**floor))


def integrator_factory(bundle: Bundle) -> Callable[[], PdrIntegrator]:
    growth = float(bundle.manifest.get('pdr_integrator', {}).get('cov_growth', 0.02))
    return lambda: PdrIntegrator(cov_growth=growth)


def single_thread_inference() -> None:
    """One small forward pass at a time runs fastest on one thread (measured: 1.2 ms per
    window vs 130 ms with 2 threads on a busy 2-core machine), and the node processes and the
    batch path then also compute with the same kernels, so they agree bit for bit."""
    import torch

    torch.set_num_threads(1)


def pdr_factory(bundle: Bundle, kind: str = 'deep') -> Callable[[], Callable]:
    if kind == 'deep':
        from ipin_loc_nodes.core.deep_pdr import PdrPredictor, load_pdr

        comp = bundle.component('pdr')
        try:
            model = load_pdr(comp.state, comp.meta)
        except (ValueError, RuntimeError, KeyError) as exc:
            raise BundleError(f'{bundle.path / "pdr.pt"}: {exc}') from None
        single_thread_inference()
        predictor = PdrPredictor(model)  # stateless: one instance serves every log
        return lambda: (lambda w: predictor.predict(w.data))
    if kind == 'classic':
        from ipin_loc_nodes.core.classic_pdr import ClassicPdr, ClassicPdrConfig

        cfg = ClassicPdrConfig.from_dict(bundle.component('classic_pdr').meta['config'])
        return lambda: ClassicPdr(cfg).step
    raise ValueError(f'unknown PDR kind {kind!r} (choose from {PDR_KINDS})')


def wifi_factory(bundle: Bundle, kind: str = 'vae') -> Callable[[], Callable]:
    if kind == 'vae':
        from ipin_loc_nodes.core.wifi_vae import WifiLocator, load_wifi

        comp = bundle.component('wifi')
        single_thread_inference()
        try:
            locator = WifiLocator(load_wifi(comp.state, comp.meta))
        except (ValueError, RuntimeError, KeyError) as exc:
            raise BundleError(f'{bundle.path / "wifi.pt"}: {exc}') from None
        return lambda: locator.locate
    if kind == 'knn':
        comp = bundle.component('knn')
        locator = load_knn(comp.state, comp.meta)
        return lambda: locator.locate
    raise ValueError(f'unknown WiFi kind {kind!r} (choose from {WIFI_KINDS})')


def knn_component(locator) -> Component:
    """A fitted KnnLocator as a bundle component (fingerprints as tensors)."""
    import torch

    state = {'fingerprints_dbm': torch.from_numpy(np.asarray(locator.fingerprints, np.float64)),
             'xy': torch.from_numpy(np.asarray(locator.xy, np.float64)),
             'floor': torch.from_numpy(np.asarray(locator.floor, np.int64))}
    meta = {'kind': 'knn', 'k': locator.k, 'vocab': locator.vocab.to_dict(),
            'calibration': locator.calibration.to_dict(), 'min_known_aps': locator.min_known_aps}
    return Component(state, meta)


def load_knn(state: dict, meta: dict):
    from ipin_loc_nodes.core.wifi_features import ApVocabulary, CovCalibration
    from ipin_loc_nodes.core.wifi_knn import KnnLocator

    return KnnLocator(ApVocabulary.from_dict(meta['vocab']), state['fingerprints_dbm'].numpy(),
                      state['xy'].numpy(), state['floor'].numpy(), int(meta['k']),
                      CovCalibration.from_dict(meta['calibration']), int(meta['min_known_aps']))


def projector_factory(bundle: Bundle) -> Callable[[], PathProjector]:
    comp = bundle.component('paths')
    arrays = {k: v.numpy() for k, v in comp.state.items()}
    cfg = comp.meta.get('config', {})
    return lambda: PathProjector.from_arrays(arrays, **cfg)


# --- running one log -------------------------------------------------------------------------

@dataclass
class BatchResult:
    """Every stage of one log. pdr: dead reckoning placed at the initial pose (map frame)."""

    log: SensorLog
    odom: list[OdomPose] = field(default_factory=list)
    wifi: list[WifiFix] = field(default_factory=list)
    fused: list[FusedPose] = field(default_factory=list)
    estimates: Estimates | None = None  # the EST.csv rows (projected, or fused without it)
    t0: float = 0.0
    xy0: tuple[float, float] = (0.0, 0.0)
    floor0: int = 0


def initial_pose(log: SensorLog, frame: LocalFrame) -> tuple[float, float, float, int]:
    """(t0, x0, y0, floor0) from the first landmark, as /initialpose carries it."""
    if len(log.posi) == 0:
        raise ValueError(f'{log.path}: no POSI line: the initial position is required')
    lm = landmarks_of(log, frame)
    return float(lm.t[0]), float(lm.xy[0, 0]), float(lm.xy[0, 1]), int(lm.floor[0])


def wifi_event(fix: WifiFix, fusion: FusionConfig) -> WifiEvent:
    """The fusion's view of a fix after the /wifi/pose round trip."""
    t = quantize_seconds(fix.t)
    if not fix.valid:
        return WifiEvent(t, float('nan'), float('nan'), np.full((2, 2), np.nan), 0, False, 0.0)
    floor_cfg = fusion.floor
    z = floor_cfg.z_of(int(fix.floor))
    return WifiEvent(t, float(fix.x), float(fix.y), np.asarray(fix.cov, float),
                     floor_of_z(z, floor_cfg), True,
                     floor_prob_round_trip(own_floor_probability(fix), floor_cfg.floor_height_m))


def run_batch(loc: Localizer, log: SensorLog) -> BatchResult:
    """The whole pipeline offline on one log; only its first POSI line is used."""
    t0, x0, y0, floor0 = initial_pose(log, loc.frame)
    res = BatchResult(log=log, t0=t0, xy0=(x0, y0), floor0=floor0)
    step = loc.make_pdr()
    integrator = loc.make_integrator()
    for w in windows_from_streams(imu_stream(log), mag_stream(log), loc.window):
        res.odom.append(integrator.step(w.t_end, step(w)))
    events: list = [OdomEvent(p.t, p.x, p.y, np.asarray(p.cov)) for p in res.odom]
    if loc.make_wifi is not None:
        locate = loc.make_wifi()
        res.wifi = [locate(scan) for scan in log.wifi]
        events += [wifi_event(f, loc.fusion) for f in res.wifi]
    pres = pressure_stream(log)
    events += [pressure_event(t, p, loc.fusion) for t, p in zip(pres.t, pres.pascal)]
    paths = loc.make_projector() if loc.make_projector is not None else None
    fusion = KalmanFusion(loc.fusion, t0, x0, y0, floor0, paths=paths)
    res.fused = fuse_events(fusion, events)
    projector = loc.make_projector() if loc.make_projector is not None else None
    final = []
    for pose in res.fused:
        floor = floor_of_z(pose.z, loc.fusion.floor)  # as decoded from /fused_pose
        x, y = (pose.x, pose.y) if projector is None else projector.project(
            pose.t, pose.x, pose.y, floor)
        final.append(FinalPose(pose.t, x, y, pose.z, floor))
    res.estimates = Estimates.from_poses(final, loc.frame)
    return res


@dataclass(frozen=True)
class FinalPose:
    t: float
    x: float
    y: float
    z: float
    floor: int
