"""WiFi novelty: the score of a scan against the training latents, the covariance inflation
and rejection it drives, and its round trip through a model's state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipin_loc_nodes.core.wifi.novelty import (
    NOVELTY_FORMAT,
    NoveltyConfig,
    NoveltyScorer,
    inflate,
)


def grid_latents() -> np.ndarray:
    """A 2-D latent grid with spacing 1: every point's 3 nearest neighbours are known."""
    xs, ys = np.meshgrid(np.arange(10.0), np.arange(10.0))
    return np.column_stack([xs.ravel(), ys.ravel()])


def test_score_is_the_mean_distance_to_the_k_nearest_training_latents():
    scorer = NoveltyScorer(grid_latents(), k=3, reference=2.0)
    # (4.5, 4.0): two neighbours at 0.5, the next two at sqrt(1.25).
    expected = (0.5 + 0.5 + math.sqrt(1.25)) / 3
    assert scorer.scores(np.array([4.5, 4.0]))[0] == pytest.approx(expected)
    assert scorer.ratio(np.array([4.5, 4.0])) == pytest.approx(expected / 2.0)
    # 20 units beyond the grid's corner (9, 9) along x: (9, 9), (9, 8) and (9, 7).
    far = scorer.scores(np.array([29.0, 9.0]))[0]
    assert far == pytest.approx((20.0 + math.sqrt(401.0) + math.sqrt(404.0)) / 3)
    # A training latent itself, its own zero distance skipped: neighbours at 1, 1, sqrt(2).
    inner = scorer.scores(np.array([[5.0, 5.0]]), exclude_self=True)[0]
    assert inner == pytest.approx(1.0)


def test_fit_takes_the_reference_from_the_held_out_scores():
    train = grid_latents()
    held = np.column_stack([np.linspace(0.0, 9.0, 40), np.full(40, 0.25)])  # 0.25 off a row
    scorer, stats = NoveltyScorer.fit(train, held, k=1, quantile=0.9)
    d = np.abs(held[:, 1:] - 0.0).ravel()  # nearest: the row y = 0, at most 0.5 along x
    nearest = np.hypot(np.minimum(held[:, 0] % 1, 1 - held[:, 0] % 1), d)
    assert scorer.reference == pytest.approx(np.quantile(nearest, 0.9))
    assert stats['n_train'] == 100 and stats['n_held_out'] == 40
    assert stats['held_out_score_quantiles']['0.5'] == pytest.approx(np.median(nearest))
    meta = scorer.meta(**stats)
    assert meta['format'] == NOVELTY_FORMAT
    again = NoveltyScorer.from_meta(train, meta)
    assert again.ratio(np.array([20.0, 0.0])) == pytest.approx(scorer.ratio(np.array([20.0,
                                                                                      0.0])))
    with pytest.raises(ValueError, match='need >= 10'):
        NoveltyScorer.fit(train, held[:5])
    with pytest.raises(ValueError, match='format'):
        NoveltyScorer.from_meta(train, {**meta, 'format': 'other'})


def test_inflation_grows_the_standard_deviations_as_the_ratio_to_the_power():
    cov = np.array([[4.0, 1.0], [1.0, 9.0]])
    cfg = NoveltyConfig(novelty_power=1.0, novelty_reject_ratio=3.0)
    np.testing.assert_array_equal(inflate(cov, 0.7, cfg), cov)  # in distribution: unchanged
    np.testing.assert_allclose(inflate(cov, 2.0, cfg), cov * 4.0)  # sigma x 2
    np.testing.assert_allclose(inflate(cov, 2.0, NoveltyConfig(novelty_power=1.5)), cov * 8.0)
    np.testing.assert_array_equal(inflate(cov, math.nan, cfg), cov)  # not scored
    np.testing.assert_array_equal(inflate(cov, 5.0, NoveltyConfig(novelty_power=0.0)), cov)
    assert not cfg.rejects(3.0) and cfg.rejects(3.01)
    assert not NoveltyConfig(novelty_reject_ratio=0.0).rejects(1e9)
    assert not cfg.rejects(math.nan)
    with pytest.raises(ValueError, match='must be >= 0'):
        NoveltyConfig(novelty_power=-1.0)


def test_bad_latents_are_refused():
    with pytest.raises(ValueError, match=r'\(N, L\)'):
        NoveltyScorer(np.zeros(5), k=3, reference=1.0)
    with pytest.raises(ValueError, match='reference > 0'):
        NoveltyScorer(grid_latents(), k=3, reference=0.0)
