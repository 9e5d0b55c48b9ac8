"""Map-free projection onto the training paths."""

from __future__ import annotations

import numpy as np
import pytest

from ipin_loc_nodes.core.projection import PathProjector, let_go_weight, training_positions
from ipin_loc_nodes.core.types import MapPose


def line(x0, x1, y, step):
    xs = np.arange(x0, x1 + 1e-9, step)
    return np.column_stack([xs, np.full(len(xs), y)])


def test_projection_lands_on_a_training_path():
    projector = PathProjector({0: line(0.0, 50.0, 0.0, 0.5)}, n_neighbours=3,
                              release_distance_m=None)
    x, y = projector.project(1.0, 10.2, 3.0, 0)
    assert y == pytest.approx(0.0, abs=1e-12)
    assert x == pytest.approx(10.2, abs=0.3)
    assert projector.project(2.0, 20.0, 0.0, 0) == (20.0, 0.0)  # on a position: that position
    assert projector.projected == 2


def test_the_guard_keeps_two_paths_apart():
    # Two corridors 5.8 m apart; a point between them, slightly nearer the south one.
    paths = {0: np.concatenate([line(0.0, 20.0, 0.0, 2.0), line(0.0, 20.0, 5.8, 2.0)])}
    blended = PathProjector(paths, n_neighbours=4, max_spread_m=100.0,
                            release_distance_m=None).project(0, 10.0, 2.8, 0)
    guarded = PathProjector(paths, n_neighbours=4, max_spread_m=3.0,
                            release_distance_m=None).project(0, 10.0, 2.8, 0)
    assert 1.0 < blended[1] < 4.8  # no man's land between the corridors
    assert guarded[1] == pytest.approx(0.0, abs=1e-12)
    assert guarded[0] == pytest.approx(10.0, abs=1e-9)  # symmetric neighbours at 8 and 12


def test_other_floor_and_far_points_pass_through():
    projector = PathProjector({0: line(0.0, 10.0, 0.0, 1.0)}, max_distance_m=5.0)
    assert projector.project(0, 3.3, 2.0, -2) == (3.3, 2.0)
    assert projector.project(0, 3.0, 9.0, 0) == (3.0, 9.0)
    assert projector.unprojected == 2
    cov = np.eye(2) * 2.0
    pose = projector.project_pose(MapPose(4.0, 3.0, 1.0, 0, cov))
    assert (pose.t, pose.x, pose.y, pose.floor) == (4.0, 3.0, 0.0, 0)
    assert pose.cov is cov  # time, floor and covariance pass through


def test_let_go_weight_is_one_then_a_raised_cosine_then_zero():
    assert let_go_weight(0.0, 1.5, 4.0) == 1.0
    assert let_go_weight(1.5, 1.5, 4.0) == 1.0
    assert let_go_weight(2.75, 1.5, 4.0) == pytest.approx(0.5)  # half way
    assert let_go_weight(1.5 + 2.5 / 3, 1.5, 4.0) == pytest.approx(0.75)  # cos(pi / 3) = 0.5
    assert let_go_weight(4.0, 1.5, 4.0) == 0.0
    assert let_go_weight(40.0, 1.5, 4.0) == 0.0
    assert let_go_weight(40.0, 1.5, None) == 1.0  # no let-go


def test_projection_lets_go_of_estimates_far_from_every_path():
    """An estimate 1 m off the corridor snaps onto it; 2.75 m off it moves half way; 5 m off
    (a corridor nobody walked in training) it stays where it is, counted as unprojected."""
    projector = PathProjector({0: line(0.0, 50.0, 0.0, 0.5)}, n_neighbours=1,
                              hold_distance_m=1.5, release_distance_m=4.0)
    assert projector.project(0, 10.0, 1.0, 0) == (10.0, 0.0)
    assert projector.project(0, 10.0, 2.75, 0) == pytest.approx((10.0, 1.375))
    assert projector.project(0, 10.0, -5.0, 0) == (10.0, -5.0)
    assert (projector.projected, projector.unprojected) == (2, 1)
    assert projector.snap(10.0, -5.0, 0) == (10.0, 0.0, 5.0)  # the snap itself has no let-go
    assert projector.snap(10.0, -5.0, 3) is None  # a floor without positions
    assert projector.distance_on_floor(60.0, 0.0, 0) == pytest.approx(10.0)  # past the end
    assert projector.distance_on_floor(10.0, 0.0, 3) == float('inf')
    with pytest.raises(ValueError, match='release_distance_m > hold_distance_m'):
        PathProjector({0: line(0.0, 5.0, 0.0, 1.0)}, hold_distance_m=4.0, release_distance_m=2.0)


def test_distance_to_paths_is_to_the_nearest_position_of_any_floor():
    projector = PathProjector({0: line(0.0, 10.0, 0.0, 1.0), 2: line(0.0, 10.0, 30.0, 1.0)})
    assert projector.distance_to_paths(5.0, 4.0) == pytest.approx(4.0)
    assert projector.distance_to_paths(5.0, 27.0) == pytest.approx(3.0)  # floor 2's path
    assert projector.distance_to_paths(13.0, 4.0) == pytest.approx(5.0)  # past the end (10, 0)
    assert projector.distance_to_paths(0.0, 0.0) == 0.0
    assert PathProjector({}).distance_to_paths(0.0, 0.0) == float('inf')


def test_save_and_load_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    projector = PathProjector({0: rng.normal(size=(20, 2)), -2: rng.normal(size=(7, 2))},
                              n_neighbours=2, max_spread_m=1.5)
    np.savez(tmp_path / 'p.npz', **projector.to_arrays())
    with np.load(tmp_path / 'p.npz') as arrays:
        loaded = PathProjector.from_arrays(arrays, **projector.config_dict())
    assert loaded.config_dict() == projector.config_dict()
    assert sorted(loaded.positions) == [-2, 0]
    for f in (0, -2):
        np.testing.assert_array_equal(loaded.positions[f], projector.positions[f])
    assert loaded.project(0, 0.3, 0.1, -2) == projector.project(0, 0.3, 0.1, -2)
    with pytest.raises(ValueError, match='unexpected array'):
        PathProjector.from_arrays({'weights': np.zeros((1, 2))})


def test_training_positions_are_spaced_by_distance():
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0], [30.0, 5.0]])
    floor = np.array([0, 0, 0, -2])  # the last segment takes the stairs
    pos = training_positions([(xy, floor)], spacing_m=0.5)
    assert len(pos[0]) == 1 + 20 + 10 and len(pos[-2]) == 1
    steps = np.linalg.norm(np.diff(pos[0][:21], axis=0), axis=1)
    np.testing.assert_allclose(steps, 0.5)


def test_bad_input():
    with pytest.raises(ValueError, match='n_neighbours'):
        PathProjector({0: np.zeros((3, 2))}, n_neighbours=0)
    with pytest.raises(ValueError, match='non-finite'):
        PathProjector({0: np.array([[np.nan, 0.0]])})
