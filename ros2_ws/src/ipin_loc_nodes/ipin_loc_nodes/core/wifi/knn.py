"""Classic WiFi fingerprinting baseline: weighted k nearest neighbours in signal space.

Every labelled training scan is a fingerprint. A fix is the 1/distance-weighted mean of the k
nearest fingerprints (Euclidean distance of dBm vectors, MISSING_DBM for unheard APs), the floor
the weighted vote, and the covariance the weighted spread of the neighbours, calibrated on
leave-one-log-out predictions of the training logs (the same calibration as the VAE;
`offline.wifi_training.fit_knn`). With an offset estimator (`features.RssOffsetEstimator`), the
fingerprints are on one reference phone's gain and each scan is brought to it before the
search; with `censor_dbm`, a missing or weaker reading counts as that level (what receivers
barely report) instead of MISSING_DBM. Readings no receiver reports are dropped first and
counted (`features.clean_scan`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from ipin_loc_msgs_py.wifi_scan import WifiScan

from ipin_loc_nodes.core.types import WifiFix
from ipin_loc_nodes.core.wifi.features import (
    DEFAULT_MIN_KNOWN_APS,
    ApVocabulary,
    CovCalibration,
    RssOffsetEstimator,
    clean_scan,
)

DISTANCE_EPS_DB = 1e-3  # keeps the weight of an exact match finite


@dataclass(frozen=True)
class KnnResult:
    """Batch predictions: xy (N, 2), floor (N,), raw covariance (N, 2, 2) before calibration."""

    xy: np.ndarray
    floor: np.ndarray
    raw_cov: np.ndarray
    floor_prob: np.ndarray  # (N, F) over KnnLocator.floors


class KnnLocator:
    """Streaming kNN locator with the `WifiFix` interface of the VAE locator."""

    def __init__(self, vocab: ApVocabulary, fingerprints_dbm: np.ndarray, xy: np.ndarray,
                 floor: np.ndarray, k: int = 5,
                 calibration: CovCalibration = CovCalibration(),
                 min_known_aps: int = DEFAULT_MIN_KNOWN_APS,
                 offsets: RssOffsetEstimator | None = None,
                 censor_dbm: float | None = None) -> None:
        if k < 1:
            raise ValueError(f'k must be at least 1, got {k}')
        if len(fingerprints_dbm) == 0:
            raise ValueError('KnnLocator: no labelled fingerprint')
        self.vocab = vocab
        self.fingerprints = np.asarray(fingerprints_dbm, np.float64)
        self.xy = np.asarray(xy, float)
        self.floor = np.asarray(floor, int)
        self.floors = tuple(sorted({int(f) for f in self.floor}))
        self.k = min(k, len(self.fingerprints))
        self.calibration = calibration
        self.min_known_aps = min_known_aps
        self.offsets = offsets
        self.censor_dbm = censor_dbm
        self._search = (self.fingerprints if censor_dbm is None
                        else np.maximum(self.fingerprints, censor_dbm))
        self.dropped: Counter = Counter()  # readings dropped by clean_scan, by reason

    def predict_dbm(self, queries_dbm: np.ndarray, exclude: np.ndarray | None = None) -> KnnResult:
        """Batch kNN. exclude (N, M) bool: fingerprints query n may not use (leave-one-out)."""
        q = np.asarray(queries_dbm, np.float64)
        if self.offsets is not None:
            q = self.offsets.correct(q)
        if self.censor_dbm is not None:
            q = np.maximum(q, self.censor_dbm)
        d = cdist(q, self._search)
        if exclude is not None:
            d = np.where(exclude, np.inf, d)
        nn = np.argsort(d, axis=1, kind='stable')[:, :self.k]
        w = 1.0 / (np.take_along_axis(d, nn, axis=1) + DISTANCE_EPS_DB)
        w /= w.sum(axis=1, keepdims=True)
        pts = self.xy[nn]  # (N, k, 2)
        mean = np.einsum('nk,nkd->nd', w, pts)
        dev = pts - mean[:, None]
        raw_cov = np.einsum('nk,nki,nkj->nij', w, dev, dev) + 1e-6 * np.eye(2)
        probs = np.stack([(w * (self.floor[nn] == f)).sum(1) for f in self.floors], axis=1)
        floor = np.asarray(self.floors)[np.argmax(probs, axis=1)]
        return KnnResult(mean, floor, raw_cov, probs)

    def locate(self, scan: WifiScan) -> WifiFix:
        scan = clean_scan(scan, self.dropped)
        n_known = self.vocab.known_count(scan)
        if n_known < self.min_known_aps:
            return WifiFix.invalid(scan.stamp, n_known)
        res = self.predict_dbm(self.vocab.vector(scan)[None])
        return WifiFix(scan.stamp, float(res.xy[0, 0]), float(res.xy[0, 1]), int(res.floor[0]),
                       self.calibration.apply(res.raw_cov[0]), True,
                       {f: float(p) for f, p in zip(self.floors, res.floor_prob[0])}, n_known)

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays, JSON-able meta): the fitted locator as a model bundle stores it."""
        arrays = {'fingerprints_dbm': np.asarray(self.fingerprints, np.float64),
                  'xy': np.asarray(self.xy, np.float64),
                  'floor': np.asarray(self.floor, np.int64)}
        meta = {'kind': 'knn', 'k': self.k, 'vocab': self.vocab.to_dict(),
                'calibration': self.calibration.to_dict(), 'min_known_aps': self.min_known_aps}
        if self.offsets is not None:
            arrays['offset_fingerprints_dbm'] = self.offsets.fingerprints_dbm
            meta['offsets'] = self.offsets.meta()
        if self.censor_dbm is not None:
            meta['censor_dbm'] = self.censor_dbm
        return arrays, meta

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], meta: dict) -> KnnLocator:
        """The inverse of `to_arrays` (bundles without an offset estimator: none)."""
        offsets = (RssOffsetEstimator.from_meta(arrays['offset_fingerprints_dbm'],
                                                meta['offsets']) if 'offsets' in meta else None)
        return cls(ApVocabulary.from_dict(meta['vocab']), arrays['fingerprints_dbm'],
                   arrays['xy'], arrays['floor'], int(meta['k']),
                   CovCalibration.from_dict(meta['calibration']), int(meta['min_known_aps']),
                   offsets, meta.get('censor_dbm'))
