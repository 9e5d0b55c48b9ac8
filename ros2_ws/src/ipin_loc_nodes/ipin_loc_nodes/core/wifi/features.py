"""WiFi features shared by the VAE and the kNN locators.

The access-point vocabulary and RSS vectors, and the covariance calibration both locators use,
so the two are judged on exactly the same inputs. The fixes they return are
`core.types.WifiFix`; the training-scan table is `offline.wifi_training.ScanTable`.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ipin_loc_msgs_py.wifi_scan import WifiScan

MISSING_DBM = -100.0  # the value of an access point not heard in a scan
STRONGEST_DBM = -30.0  # top of the normalised range (stronger readings are clipped)
DEFAULT_MIN_KNOWN_APS = 3
RSS_RANGE_DBM = (-120.0, 0.0)  # what a receiver can report; a reading outside is dropped
# Reasons a reading is dropped from a scan (`clean_scan`), as counted on /diagnostics.
DROP_RSS_OUT_OF_RANGE = 'rss out of range'
DROP_DUPLICATE_BSSID = 'duplicate bssid'
DROP_REASONS = (DROP_RSS_OUT_OF_RANGE, DROP_DUPLICATE_BSSID)
# Fractions of a 2-D Gaussian inside its 1-sigma and 2-sigma ellipses: chi-square(2) cdf at 1, 4.
CHI2_2D_1SIGMA = 1.0 - math.exp(-0.5)
CHI2_2D_2SIGMA = 1.0 - math.exp(-2.0)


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


def clean_scan(scan: WifiScan, dropped: Counter | None = None) -> WifiScan:
    """The scan without the readings no receiver reports: RSS outside RSS_RANGE_DBM, and the
    weaker readings of a BSSID heard twice (the strongest kept). Each dropped reading is
    counted in `dropped` under its reason (DROP_*); a clean scan is returned as is."""
    lo, hi = RSS_RANGE_DBM
    best: dict[str, int] = {}
    n_range = 0
    for i, ap in enumerate(scan.access_points):
        if not lo <= ap.rss_dbm <= hi:
            n_range += 1
            continue
        j = best.get(ap.bssid)
        if j is None or ap.rss_dbm > scan.access_points[j].rss_dbm:
            best[ap.bssid] = i
    n_kept = len(best)
    if n_kept == len(scan.access_points):
        return scan
    if dropped is not None:
        if n_range:
            dropped[DROP_RSS_OUT_OF_RANGE] += n_range
        if len(scan.access_points) - n_range - n_kept:
            dropped[DROP_DUPLICATE_BSSID] += len(scan.access_points) - n_range - n_kept
    return replace(scan, access_points=tuple(scan.access_points[i] for i in sorted(best.values())))


def heard(dbm: np.ndarray, missing_dbm: float = MISSING_DBM) -> np.ndarray:
    """Which readings are of an access point heard (above the missing value)."""
    return np.asarray(dbm) > missing_dbm


def shift_heard(dbm: np.ndarray, offset_db: np.ndarray | float,
                missing_dbm: float = MISSING_DBM) -> np.ndarray:
    """dBm with `offset_db` (a scalar, or one per row) added to every heard AP, unheard ones
    left at the missing value: a phone's receiver gain removed."""
    v = np.asarray(dbm, np.float64)
    off = np.asarray(offset_db, np.float64)
    off = off[:, None] if off.ndim == 1 else off
    return np.where(heard(v, missing_dbm), np.maximum(v + off, missing_dbm), missing_dbm)


def mean_common_difference(dbm: np.ndarray, refs: np.ndarray,
                           missing_dbm: float = MISSING_DBM) -> np.ndarray:
    """(N, M): for scans (N, D) and reference scans (M, D), the mean over the APs both heard
    of reference - scan (NaN where they share none)."""
    q = np.atleast_2d(np.asarray(dbm, np.float64))
    f = np.atleast_2d(np.asarray(refs, np.float64))
    hq = heard(q, missing_dbm).astype(np.float64)
    hf = heard(f, missing_dbm).astype(np.float64)
    inter = hq @ hf.T
    diff_sum = hq @ (hf * f).T - (hq * q) @ hf.T
    return np.where(inter > 0, diff_sum / np.maximum(inter, 1.0), np.nan)


def median_offset(diffs: np.ndarray, max_offset_db: float) -> np.ndarray:
    """(N,) the median over each row of (N, K) mean differences (NaN: no common AP, skipped;
    0 for a row of none), clipped to +-max_offset_db."""
    d = np.sort(np.atleast_2d(np.asarray(diffs, np.float64)), axis=1)  # NaN sort last
    n = np.isfinite(d).sum(axis=1)
    rows = np.arange(len(d))
    lo = np.take_along_axis(d, np.maximum((n - 1) // 2, 0)[:, None], axis=1)[:, 0]
    hi = np.take_along_axis(d, np.minimum(n // 2, d.shape[1] - 1)[:, None], axis=1)[:, 0]
    out = np.where(n > 0, 0.5 * (lo + hi), 0.0)
    out[rows[n == 0]] = 0.0
    return np.clip(out, -max_offset_db, max_offset_db)


@dataclass(frozen=True)
class RssOffsetEstimator:
    """A scan's receiver offset (dB to add to it) against reference fingerprints.

    Phones differ by several dB in what they read from the same AP at the same place (in the
    IPIN 2023 logs the SM-G930F reads about 7 dB below the SM-A520F). A scan's offset is the
    median, over the `neighbours` reference scans with the most similar set of heard APs
    (Jaccard index: the set does not depend on the gain), of the mean difference reference -
    scan over the APs both heard; clipped to +-max_offset_db. Stateless: one scan at a time.
    """

    fingerprints_dbm: np.ndarray  # (M, D) reference scans, on the reference gain
    neighbours: int = 10
    max_offset_db: float = 15.0
    missing_dbm: float = MISSING_DBM
    _heard: np.ndarray = field(init=False, repr=False, compare=False)
    _n_heard: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        fp = np.asarray(self.fingerprints_dbm, np.float64)
        if fp.ndim != 2 or len(fp) == 0:
            raise ValueError(f'RssOffsetEstimator: need (M, D) fingerprints, got {fp.shape}')
        if self.neighbours < 1:
            raise ValueError(f'RssOffsetEstimator: neighbours must be >= 1, got '
                             f'{self.neighbours}')
        object.__setattr__(self, 'fingerprints_dbm', fp)
        object.__setattr__(self, '_heard', heard(fp, self.missing_dbm).astype(np.float64))
        object.__setattr__(self, '_n_heard', self._heard.sum(axis=1))

    def offsets(self, dbm: np.ndarray) -> np.ndarray:
        """(N,) offsets in dB of the scans (N, D) (0 for a scan sharing no AP)."""
        q = np.atleast_2d(np.asarray(dbm, np.float64))
        hq = heard(q, self.missing_dbm).astype(np.float64)
        inter = hq @ self._heard.T  # (N, M) APs heard by both
        union = hq.sum(1)[:, None] + self._n_heard[None, :] - inter
        jac = inter / np.maximum(union, 1.0)
        m = min(self.neighbours, jac.shape[1])
        nn = np.argsort(-jac, axis=1, kind='stable')[:, :m]
        diff = np.stack([mean_common_difference(q[i], self.fingerprints_dbm[nn[i]],
                                                self.missing_dbm)[0] for i in range(len(q))])
        return median_offset(diff, self.max_offset_db)

    def correct(self, dbm: np.ndarray) -> np.ndarray:
        """The scans (N, D) on the reference gain."""
        q = np.atleast_2d(np.asarray(dbm, np.float64))
        return shift_heard(q, self.offsets(q), self.missing_dbm)

    def meta(self) -> dict:
        return {'neighbours': self.neighbours, 'max_offset_db': self.max_offset_db,
                'missing_dbm': self.missing_dbm}

    @classmethod
    def from_meta(cls, fingerprints_dbm: np.ndarray, meta: dict) -> RssOffsetEstimator:
        return cls(np.asarray(fingerprints_dbm, np.float64), int(meta['neighbours']),
                   float(meta['max_offset_db']), float(meta['missing_dbm']))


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
