"""What survives a trip through the graph's messages, as pure functions.

The nodes encode and decode messages with these functions (in `conversions.py`) and the batch
path applies the same round trips to its values, so both feed the core bit for bit the same
numbers. PoseWithCovariance has no field for a floor probability, so a WiFi fix carries it in
its z variance: var_z = (1 - p) * floor_height^2.
"""

from __future__ import annotations

import numpy as np

from ipin_loc_msgs_py.local_frame import quantize_seconds

from ipin_loc_nodes.core.floor import FloorConfig

__all__ = ['quantize_seconds', 'floor_prob_to_z_var', 'z_var_to_floor_prob', 'floor_of_z',
           'floor_prob_round_trip', 'own_floor_probability']


def own_floor_probability(fix) -> float:
    """P(the fix's own floor), the number a /wifi/pose carries: WifiFix.floor_prob is a dict
    floor -> probability (a floor missing from it counts as sure) or a number."""
    p = getattr(fix, 'floor_prob', 1.0)
    return float(p.get(int(fix.floor), 1.0)) if isinstance(p, dict) else float(p)


def floor_prob_to_z_var(p: float, floor_height_m: float) -> float:
    return (1.0 - float(p)) * floor_height_m * floor_height_m


def z_var_to_floor_prob(var_z: float, floor_height_m: float) -> float:
    return 1.0 - float(var_z) / (floor_height_m * floor_height_m)


def floor_prob_round_trip(p: float, floor_height_m: float) -> float:
    """The floor probability that a receiver decodes from a fix published with p."""
    return z_var_to_floor_prob(floor_prob_to_z_var(p, floor_height_m), floor_height_m)


def floor_of_z(z: float, config: FloorConfig) -> int:
    """The floor whose z (config.z_of) is nearest to z; inverse of FloorConfig.z_of."""
    if config.floor_z:
        known = sorted(config.floor_z)
        lo, hi = known[0], known[-1]
        candidates = range(lo - 10, hi + 11)
    else:
        f = int(np.rint(z / config.floor_height_m))
        candidates = range(f - 1, f + 2)
    return min(candidates, key=lambda f: (abs(config.z_of(f) - z), abs(f)))
