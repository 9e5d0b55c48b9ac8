"""Classic WiFi fingerprinting baseline: weighted k nearest neighbours in signal space.

Every labelled training scan is a fingerprint. A fix is the 1/distance-weighted mean of the k
nearest fingerprints (Euclidean distance of dBm vectors, MISSING_DBM for unheard APs), the floor
the weighted vote, and the covariance the weighted spread of the neighbours, calibrated on
leave-one-log-out predictions of the training logs (the same calibration as the VAE).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from ipin_loc_msgs_py.local_frame import LocalFrame
from ipin_loc_msgs_py.wifi_scan import WifiScan

from ipin_loc_nodes.core.getsensordata import SensorLog
from ipin_loc_nodes.core.wifi_features import (
    DEFAULT_MIN_KNOWN_APS, LABEL_FNS, ApVocabulary, CovCalibration, LabelFn, WifiFix,
    calibrate_covariance, scan_table)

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
                 min_known_aps: int = DEFAULT_MIN_KNOWN_APS) -> None:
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

    def predict_dbm(self, queries_dbm: np.ndarray, exclude: np.ndarray | None = None) -> KnnResult:
        """Batch kNN. exclude (N, M) bool: fingerprints query n may not use (leave-one-out)."""
        q = np.asarray(queries_dbm, np.float64)
        d = cdist(q, self.fingerprints)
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
        n_known = self.vocab.known_count(scan)
        if n_known < self.min_known_aps:
            return WifiFix.invalid(scan.stamp, n_known)
        res = self.predict_dbm(self.vocab.vector(scan)[None])
        return WifiFix(scan.stamp, float(res.xy[0, 0]), float(res.xy[0, 1]), int(res.floor[0]),
                       self.calibration.apply(res.raw_cov[0]), True,
                       {f: float(p) for f, p in zip(self.floors, res.floor_prob[0])}, n_known)


def fit_knn(logs: Sequence[SensorLog], frame: LocalFrame, k: int = 5,
            min_known_aps: int = DEFAULT_MIN_KNOWN_APS,
            labels: str = 'constant', label_fn: LabelFn | None = None) -> KnnLocator:
    """kNN on every labelled scan of `logs` (positions from LABEL_FNS[labels] unless
    `label_fn`); covariance calibrated on leave-one-log-out predictions."""
    table = scan_table(logs, frame, label_fn or LABEL_FNS[labels])
    vocab = ApVocabulary.from_scans(table.scans)
    keep = table.labelled & np.array([vocab.known_count(s) >= min_known_aps for s in table.scans])
    lab = table.subset(keep)
    if len(np.unique(lab.log_index)) < 2:
        raise ValueError('fit_knn: need labelled scans from at least two logs to calibrate')
    fp = vocab.matrix(lab.scans)
    loc = KnnLocator(vocab, fp, lab.xy, lab.floor, k, min_known_aps=min_known_aps)
    held_out = loc.predict_dbm(fp, exclude=lab.log_index[:, None] == lab.log_index[None, :])
    loc.calibration = calibrate_covariance(held_out.xy - lab.xy, held_out.raw_cov)
    return loc
