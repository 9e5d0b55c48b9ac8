"""WiFi features shared by the VAE and the kNN locators.

The access-point vocabulary and RSS vectors, the training-scan table (positions of the scans
between the first and last landmark), the `WifiFix` both locators return and the covariance
calibration both use, so the two are judged on exactly the same inputs.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ipin_loc_msgs_py.local_frame import LocalFrame
from ipin_loc_msgs_py.wifi_scan import WifiScan

from ipin_loc_nodes.core.getsensordata import SensorLog
from ipin_loc_nodes.core.landmarks import interpolate_constant_speed, landmarks_of

MISSING_DBM = -100.0  # the value of an access point not heard in a scan
STRONGEST_DBM = -30.0  # top of the normalised range (stronger readings are clipped)
DEFAULT_MIN_KNOWN_APS = 3
# Fractions of a 2-D Gaussian inside its 1-sigma and 2-sigma ellipses: chi-square(2) cdf at 1, 4.
CHI2_2D_1SIGMA = 1.0 - math.exp(-0.5)
CHI2_2D_2SIGMA = 1.0 - math.exp(-2.0)

# A function giving (xy (N, 2), floor (N,)) of one log at times inside its landmarks.
LabelFn = Callable[[SensorLog, LocalFrame, np.ndarray], tuple[np.ndarray, np.ndarray]]


def constant_speed_labels(log: SensorLog, frame: LocalFrame,
                          times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scan positions on the straight line between landmarks at constant speed per segment."""
    return interpolate_constant_speed(landmarks_of(log, frame), times)


def step_labels(log: SensorLog, frame: LocalFrame,
                times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scan positions between landmarks advancing with the detected steps (pauses kept)."""
    from ipin_loc_nodes.core.pseudo_labels import pseudo_positions

    xy, floor, _ = pseudo_positions(log, frame, times, mode='steps')
    return xy, floor


LABEL_FNS: dict[str, LabelFn] = {'constant': constant_speed_labels, 'steps': step_labels}


@dataclass(frozen=True)
class ApVocabulary:
    """The access points a model knows (BSSIDs heard in training) and the RSS normalisation.

    `vector` gives dBm with MISSING_DBM for unheard APs; `normalise` maps dBm linearly to [0, 1]
    (MISSING_DBM -> 0, STRONGEST_DBM -> 1), the positive representation fingerprinting uses.
    """

    bssids: tuple[str, ...]
    missing_dbm: float = MISSING_DBM
    strongest_dbm: float = STRONGEST_DBM
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.bssids:
            raise ValueError('ApVocabulary: no access points (the training scans heard none)')
        if len(set(self.bssids)) != len(self.bssids):
            raise ValueError('ApVocabulary: duplicate BSSIDs')
        if not self.strongest_dbm > self.missing_dbm:
            raise ValueError('ApVocabulary: strongest_dbm must be above missing_dbm')
        object.__setattr__(self, 'bssids', tuple(self.bssids))
        object.__setattr__(self, '_index', {b: i for i, b in enumerate(self.bssids)})

    @classmethod
    def from_scans(cls, scans: Iterable[WifiScan], min_scans: int = 2,
                   missing_dbm: float = MISSING_DBM) -> ApVocabulary:
        """APs heard in at least `min_scans` scans (rarer ones carry no fingerprint), sorted."""
        counts = Counter(b for s in scans for b in {ap.bssid for ap in s.access_points})
        return cls(tuple(sorted(b for b, n in counts.items() if n >= min_scans)), missing_dbm)

    def __len__(self) -> int:
        return len(self.bssids)

    def known_count(self, scan: WifiScan) -> int:
        return len({ap.bssid for ap in scan.access_points if ap.bssid in self._index})

    def vector(self, scan: WifiScan) -> np.ndarray:
        """(D,) float32 RSS in dBm; an AP heard twice in a scan keeps its strongest reading."""
        v = np.full(len(self.bssids), self.missing_dbm, dtype=np.float32)
        for ap in scan.access_points:
            i = self._index.get(ap.bssid)
            if i is not None:
                v[i] = max(v[i], max(ap.rss_dbm, self.missing_dbm))
        return v

    def matrix(self, scans: Sequence[WifiScan]) -> np.ndarray:
        """(N, D) float32 dBm."""
        if not scans:
            return np.empty((0, len(self.bssids)), dtype=np.float32)
        return np.stack([self.vector(s) for s in scans])

    def normalise(self, dbm: np.ndarray) -> np.ndarray:
        span = self.strongest_dbm - self.missing_dbm
        return np.clip((np.asarray(dbm, np.float32) - self.missing_dbm) / span, 0.0, 1.0)

    def to_dict(self) -> dict:
        return {'bssids': list(self.bssids), 'missing_dbm': self.missing_dbm,
                'strongest_dbm': self.strongest_dbm}

    @classmethod
    def from_dict(cls, d: dict) -> ApVocabulary:
        return cls(tuple(d['bssids']), float(d['missing_dbm']), float(d['strongest_dbm']))


@dataclass(frozen=True)
class WifiFix:
    """One WiFi position fix in the map frame.

    t: scan time (s); x, y: metres; floor: most probable floor; cov: (2, 2) m^2, calibrated;
    floor_prob: probability of each floor seen in training. valid=False (fewer than the
    model's minimum of known APs): the fix must not be used, x, y and cov are NaN.
    """

    t: float
    x: float
    y: float
    floor: int
    cov: np.ndarray
    valid: bool
    floor_prob: dict[int, float]
    n_known_aps: int = 0

    @classmethod
    def invalid(cls, t: float, n_known_aps: int) -> WifiFix:
        return cls(float(t), math.nan, math.nan, 0, np.full((2, 2), math.nan), False, {},
                   n_known_aps)


@dataclass(frozen=True)
class ScanTable:
    """All WiFi scans of a set of logs, in log order, with positions where they are known.

    log_index (N,) which log; t (N,); labelled (N,) True between the first and last landmark;
    xy (N, 2) and floor (N,) valid where labelled (NaN / 0 elsewhere).
    """

    scans: list[WifiScan]
    log_index: np.ndarray
    t: np.ndarray
    labelled: np.ndarray
    xy: np.ndarray
    floor: np.ndarray

    def __len__(self) -> int:
        return len(self.scans)

    def subset(self, mask: np.ndarray) -> ScanTable:
        idx = np.flatnonzero(mask)
        return ScanTable([self.scans[i] for i in idx], self.log_index[idx], self.t[idx],
                         self.labelled[idx], self.xy[idx], self.floor[idx])


def scan_table(logs: Sequence[SensorLog], frame: LocalFrame,
               label_fn: LabelFn = constant_speed_labels) -> ScanTable:
    """Scans of `logs` with positions from `label_fn` between each log's first and last landmark
    (a log with fewer than two landmarks gives only unlabelled scans)."""
    scans: list[WifiScan] = []
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ('log', 't', 'lab', 'xy', 'floor')}
    for i, log in enumerate(logs):
        t = np.array([s.stamp for s in log.wifi], dtype=float)
        lab = np.zeros(len(t), dtype=bool)
        xy = np.full((len(t), 2), np.nan)
        floor = np.zeros(len(t), dtype=int)
        if len(log.posi) >= 2 and len(t):
            lm = landmarks_of(log, frame)
            lab = (t >= lm.t[0]) & (t <= lm.t[-1])
            if lab.any():
                xy[lab], floor[lab] = label_fn(log, frame, t[lab])
        scans.extend(log.wifi)
        for key, arr in zip(parts, (np.full(len(t), i), t, lab, xy, floor)):
            parts[key].append(arr)
    if not scans:
        raise ValueError('scan_table: the logs hold no WiFi scan')
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return ScanTable(scans, cat['log'].astype(int), cat['t'], cat['lab'], cat['xy'],
                     cat['floor'].astype(int))


def split_logs(logs: Sequence[SensorLog], val_fraction: float, seed: int) -> np.ndarray:
    """Boolean mask of validation logs: a seeded random `val_fraction` of the logs of each
    group with the same floors (so floor changes and every floor appear in both parts when
    the group has at least two logs)."""
    rng = np.random.default_rng(seed)
    groups: dict[tuple[int, ...], list[int]] = {}
    for i, log in enumerate(logs):
        groups.setdefault(tuple(sorted({int(f) for f in log.posi[:, 4]})), []).append(i)
    val = np.zeros(len(logs), dtype=bool)
    for key in sorted(groups):
        members = groups[key]
        n_val = int(round(val_fraction * len(members)))
        if len(members) >= 2 and val_fraction > 0:
            n_val = min(max(n_val, 1), len(members) - 1)
            val[rng.permutation(members)[:n_val]] = True
    return val


def mahalanobis_sq(errors: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """(N,) e^T C^-1 e for errors (N, 2) and covariances (N, 2, 2)."""
    e = np.asarray(errors, float)
    return np.einsum('ni,nij,nj->n', e, np.linalg.inv(np.asarray(covs, float)), e)


def coverage(errors: np.ndarray, covs: np.ndarray) -> tuple[float, float]:
    """Fractions of errors inside the 1-sigma and 2-sigma ellipses (targets 0.393, 0.865)."""
    d2 = mahalanobis_sq(errors, covs)
    return float(np.mean(d2 <= 1.0)), float(np.mean(d2 <= 4.0))


@dataclass(frozen=True)
class CovCalibration:
    """cov = scale * raw_cov + base_var_m2 * I: fitted so the 1- and 2-sigma coverage of
    held-out errors match chi-square(2)."""

    scale: float = 1.0
    base_var_m2: float = 0.0

    def apply(self, raw_cov: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(raw_cov, float) + self.base_var_m2 * np.eye(2)

    def to_dict(self) -> dict:
        return {'scale': self.scale, 'base_var_m2': self.base_var_m2}

    @classmethod
    def from_dict(cls, d: dict) -> CovCalibration:
        return cls(float(d['scale']), float(d['base_var_m2']))


def calibrate_covariance(errors: np.ndarray, raw_covs: np.ndarray) -> CovCalibration:
    """Grid search of (scale, base variance) for the coverage targets; among near-equal fits,
    the one with the smallest Gaussian negative log-likelihood (the tightest honest ellipses)."""
    e = np.asarray(errors, float)
    raw = np.asarray(raw_covs, float)
    if len(e) < 10:
        raise ValueError(f'calibrate_covariance: {len(e)} held-out errors, need at least 10')
    # In the eigenbasis of each raw covariance, scale * raw + base * I is diagonal.
    lam, vec = np.linalg.eigh(raw)  # (N, 2), (N, 2, 2)
    proj_sq = np.einsum('nij,ni->nj', vec, e) ** 2
    typical = float(np.median(np.sum(e**2, axis=1)) / 2.0) + 1e-6  # per-axis variance scale
    raw_tr = float(np.median(lam.sum(axis=1)) / 2.0) + 1e-12
    scales = np.concatenate([[0.0], np.geomspace(1e-2, 1e2, 41)]) * typical / raw_tr
    bases = np.concatenate([[0.0], np.geomspace(1e-3, 1e1, 41)]) * typical
    var = scales[:, None, None, None] * lam + bases[None, :, None, None] + 1e-12  # (S, B, N, 2)
    d2 = np.sum(proj_sq / var, axis=-1)
    miss = ((np.mean(d2 <= 1.0, axis=-1) - CHI2_2D_1SIGMA) ** 2
            + (np.mean(d2 <= 4.0, axis=-1) - CHI2_2D_2SIGMA) ** 2)
    nll = np.mean(0.5 * d2 + 0.5 * np.sum(np.log(var), axis=-1), axis=-1)
    nll[0, 0] = np.inf  # scale 0 and base 0: no covariance at all
    order = np.lexsort((nll.ravel(), np.round(miss.ravel(), 4)))
    i, j = np.unravel_index(order[0], miss.shape)
    return CovCalibration(float(scales[i]), float(bases[j]))
