"""How unlike the training scans a WiFi scan is, and what that does to its fix's covariance.

A locator's calibrated covariance holds for scans like the ones it was calibrated on. On a route
not walked in training the fix can be tens of metres off with the same covariance. The novelty
ratio says how far out of distribution a scan is: its score (the mean distance of its VAE latent
mean to the k nearest latents of the training scans) over the same score's `reference_quantile`
on the scans of the held-out training logs (fitted at training time, stored in the model
bundle). A fix whose ratio exceeds 1 gets its covariance multiplied by ratio^(2 * power), so its
standard deviations grow as ratio^power; beyond `reject_ratio` it is rejected (no fix, counted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ipin_loc_nodes.core.settings import setting

NOVELTY_FORMAT = 'ipin-loc wifi novelty 1'
LATENTS_KEY = 'novelty_latents'  # the training latents in the wifi component's tensors


@dataclass(frozen=True)
class NoveltyConfig:
    """Run-time use of the novelty ratio; each description is a wifi_locator parameter's."""

    novelty_power: float = setting(
        1.0, 'WiFi novelty: a fix whose novelty ratio r (its scan latent distance to the '
        "training scans over the held-out logs' reference quantile) exceeds 1 gets its "
        'standard deviations multiplied by r^power; 0: no inflation.')
    novelty_reject_ratio: float = setting(
        3.0, 'WiFi novelty: a fix whose novelty ratio exceeds this is rejected (published as '
        'no fix, counted); 0: never rejected.')

    def __post_init__(self) -> None:
        if not self.novelty_power >= 0 or not self.novelty_reject_ratio >= 0:
            raise ValueError('novelty_power and novelty_reject_ratio must be >= 0')

    def inflation(self, ratio: float) -> float:
        """Factor on the covariance of a fix with this novelty ratio (1 at or below 1)."""
        return max(1.0, float(ratio)) ** (2.0 * self.novelty_power)

    def rejects(self, ratio: float) -> bool:
        return self.novelty_reject_ratio > 0 and ratio > self.novelty_reject_ratio


class NoveltyScorer:
    """Mean distance of a latent to its k nearest training latents, over the reference."""

    def __init__(self, latents: np.ndarray, k: int, reference: float) -> None:
        lat = np.asarray(latents, float)
        if lat.ndim != 2 or len(lat) == 0:
            raise ValueError(f'novelty: need (N, L) training latents, got shape {lat.shape}')
        if k < 1 or not reference > 0:
            raise ValueError(f'novelty: need k >= 1 and reference > 0, got {k}, {reference}')
        self.latents = lat
        self.k = int(min(k, len(lat)))
        self.reference = float(reference)
        self._tree = cKDTree(lat)

    def scores(self, latents: np.ndarray, exclude_self: bool = False) -> np.ndarray:
        """(N,) mean distance to the k nearest training latents (exclude_self: the query is
        itself a training latent, skip its zero distance)."""
        q = np.atleast_2d(np.asarray(latents, float))
        k = self.k + (1 if exclude_self else 0)
        dist, _ = self._tree.query(q, k=k)
        dist = np.asarray(dist).reshape(len(q), k)
        return dist[:, 1:].mean(axis=1) if exclude_self else dist.mean(axis=1)

    def ratio(self, latent: np.ndarray) -> float:
        return float(self.scores(latent)[0] / self.reference)

    def meta(self, **extra) -> dict:
        return {'format': NOVELTY_FORMAT, 'k': self.k, 'reference': self.reference, **extra}

    @classmethod
    def fit(cls, train_latents: np.ndarray, held_out_latents: np.ndarray, k: int = 3,
            quantile: float = 0.9) -> tuple[NoveltyScorer, dict]:
        """The scorer whose reference is the `quantile` of the held-out scans' scores, and the
        held-out statistics (JSON-able) for the bundle's record."""
        if len(held_out_latents) < 10:
            raise ValueError(f'novelty: {len(held_out_latents)} held-out scans, need >= 10')
        probe = cls(train_latents, k, 1.0)
        held = probe.scores(held_out_latents)
        reference = float(np.quantile(held, quantile))
        if not reference > 0:
            raise ValueError('novelty: held-out scans coincide with training scans')
        stats = {'reference_quantile': quantile,
                 'held_out_score_quantiles': {str(q): float(np.quantile(held, q))
                                              for q in (0.5, 0.9, 0.99)},
                 'n_train': int(len(train_latents)), 'n_held_out': int(len(held))}
        return cls(train_latents, k, reference), stats

    @classmethod
    def from_meta(cls, latents: np.ndarray, meta: dict) -> NoveltyScorer:
        if meta.get('format') != NOVELTY_FORMAT:
            raise ValueError(f'novelty: format {meta.get("format")!r}, expected '
                             f'{NOVELTY_FORMAT!r}')
        return cls(latents, int(meta['k']), float(meta['reference']))


def inflate(cov: np.ndarray, ratio: float, config: NoveltyConfig) -> np.ndarray:
    """The covariance of a fix with this novelty ratio (NaN ratio: unchanged)."""
    if not math.isfinite(ratio):
        return np.asarray(cov, float)
    return np.asarray(cov, float) * config.inflation(ratio)
