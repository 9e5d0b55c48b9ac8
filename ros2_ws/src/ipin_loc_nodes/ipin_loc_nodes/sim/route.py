"""A walker and the route it walks: shortest paths on the building's graph between random
targets, straight between nodes, a landmark (POSI) at every node reached, pauses at some of
them, after a calibration phase and a static phase like the real logs. A route can be walked
again by another walker (`follow_route`), as the real trials are repeated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from ipin_loc_nodes.sim.building import STAIRS_RUN_M, STAIRS_STEPS, Building

CALIBRATION_S = (20.0, 40.0)  # arbitrary phone motion, then the same range static


MIN_DURATION_S = 100.0


@dataclass(frozen=True)
class Walker:
    """Per-log gait and phone holding."""

    step_hz: float
    step_m: float
    stairs_hz: float
    tilt_rad: float  # phone pitch: top edge raised above horizontal
    hold_yaw_rad: float  # phone yaw relative to the walking direction
    bounce: float  # vertical acceleration amplitude, m/s^2

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Walker:
        return cls(step_hz=rng.uniform(1.6, 2.0), step_m=rng.uniform(0.55, 0.75),
                   stairs_hz=rng.uniform(1.3, 1.6), tilt_rad=np.radians(rng.uniform(30.0, 50.0)),
                   hold_yaw_rad=np.radians(rng.normal(0.0, 4.0)), bounce=rng.uniform(1.2, 1.8))


@dataclass(frozen=True)
class Route:
    """Knots of a piecewise-linear walk: t (M,), xyz (M, 3); moving (M-1,) and step_hz (M-1,)
    per interval; landmarks: times, node ids (POSI rows)."""

    t: np.ndarray
    xyz: np.ndarray
    moving: np.ndarray
    step_hz: np.ndarray
    landmark_t: np.ndarray
    landmark_node: np.ndarray
    calibration_end: float


def plan_route(building: Building, walker: Walker, rng: np.random.Generator,
               duration_s: float) -> Route:
    """Calibration + static at a start node, then shortest paths to random targets (the first
    on another floor) until the walking budget is used; pauses at ~20 % of the landmarks."""
    xyz = building.node_xyz()
    lengths = building.edge_length()
    n = len(xyz)
    a, b = building.edges.T
    graph = csr_matrix((np.r_[lengths, lengths], (np.r_[a, b], np.r_[b, a])), shape=(n, n))
    stairs = _stairs_edges(building)
    calib = rng.uniform(*CALIBRATION_S)
    static = rng.uniform(*CALIBRATION_S)
    t_walk0 = calib + static
    tail = rng.uniform(1.5, 4.0)
    budget = duration_s - t_walk0 - tail
    if budget < 20.0:
        raise ValueError(f'duration {duration_s:.0f} s leaves {budget:.0f} s of walking after '
                         f'the calibration phase; use at least {MIN_DURATION_S:.0f} s')
    node = int(rng.integers(0, n))
    knots_t, knots_node, moving, hz = [0.0, t_walk0], [node, node], [False], []
    hz.append(0.0)
    lm_t, lm_node = [t_walk0], [node]
    t = t_walk0
    first = True
    while t - t_walk0 < budget:
        floor = building.nodes[node, 2]
        choices = [k for k in range(n) if k != node
                   and (not first or len(building.floors) == 1 or building.nodes[k, 2] != floor)]
        target = int(rng.choice(choices))
        first = False
        _, pred = dijkstra(graph, indices=node, return_predecessors=True)
        path = [target]
        while path[-1] != node:
            path.append(int(pred[path[-1]]))
        for nxt in reversed(path[:-1]):
            duration, step_hz = _walk_leg(walker, rng, xyz, stairs, node, nxt)
            t += duration
            knots_t.append(t)
            knots_node.append(nxt)
            moving.append(True)
            hz.append(step_hz)
            lm_t.append(t)
            lm_node.append(nxt)
            node = nxt
            if t - t_walk0 >= budget:
                break
            if rng.random() < 0.2:
                t += rng.uniform(3.0, 15.0)
                knots_t.append(t)
                knots_node.append(node)
                moving.append(False)
                hz.append(0.0)
                lm_t.append(t)
                lm_node.append(node)
    return _standing_end(xyz, knots_t, knots_node, moving, hz, t + tail, lm_t, lm_node, calib)


def _standing_end(xyz: np.ndarray, knots_t: list[float], knots_node: list[int],
                  moving: list[bool], hz: list[float], t_end: float, lm_t: list[float],
                  lm_node: list[int], calib: float) -> Route:
    """The route from its knots, standing at the last node until t_end."""
    return Route(t=np.array(knots_t + [t_end]), xyz=xyz[knots_node + knots_node[-1:]],
                 moving=np.array(moving + [False]), step_hz=np.array(hz + [0.0]),
                 landmark_t=np.array(lm_t), landmark_node=np.array(lm_node),
                 calibration_end=calib)


def _stairs_edges(building: Building) -> set[frozenset[int]]:
    return {frozenset(map(int, e)) for e, k in zip(building.edges, building.edge_kind)
            if k == 'stairs'}


def _walk_leg(walker: Walker, rng: np.random.Generator, xyz: np.ndarray,
              stairs: set[frozenset[int]], node: int, nxt: int) -> tuple[float, float]:
    """(seconds, step rate) of one straight leg node -> nxt at this walker's gait, +-6 %."""
    speed_var = rng.uniform(0.94, 1.06)
    if frozenset((node, nxt)) in stairs:
        step_hz = walker.stairs_hz * speed_var
        return float(np.linalg.norm(xyz[nxt, :2] - xyz[node, :2])
                     / (step_hz * STAIRS_RUN_M / STAIRS_STEPS)), step_hz
    step_hz = walker.step_hz * speed_var
    return float(np.linalg.norm(xyz[nxt] - xyz[node]) / (step_hz * walker.step_m)), step_hz


def follow_route(building: Building, walker: Walker, rng: np.random.Generator,
                 route: Route) -> Route:
    """Another walk of `route`'s landmark sequence (the same nodes in the same order, pausing
    where it paused) at this walker's gait, with its own calibration and static phases, speed
    variation and pause lengths: a repetition of a trial. Its length follows from the walker's
    speed, not from a duration."""
    xyz = building.node_xyz()
    stairs = _stairs_edges(building)
    calib = rng.uniform(*CALIBRATION_S)
    static = rng.uniform(*CALIBRATION_S)
    t = calib + static
    tail = rng.uniform(1.5, 4.0)
    nodes = route.landmark_node.tolist()
    knots_t, knots_node, moving, hz = [0.0, t], [nodes[0], nodes[0]], [False], [0.0]
    lm_t = [t]
    for node, nxt in zip(nodes, nodes[1:]):
        if nxt == node:  # a pause where the first walk paused
            duration, step_hz = rng.uniform(3.0, 15.0), 0.0
        else:
            duration, step_hz = _walk_leg(walker, rng, xyz, stairs, node, nxt)
        t += duration
        knots_t.append(t)
        knots_node.append(nxt)
        moving.append(nxt != node)
        hz.append(step_hz)
        lm_t.append(t)
    return _standing_end(xyz, knots_t, knots_node, moving, hz, t + tail, lm_t, nodes, calib)
