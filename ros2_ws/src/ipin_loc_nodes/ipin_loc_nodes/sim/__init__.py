"""Synthetic GetSensorData logs: a multi-floor building, a walker and a phone, from one seed.

Why: the pipeline must be trainable and testable without the real IPIN data, and the synthetic
logs must look like real ones to every consumer (same header, tags, rates, units, landmark
protocol), so an algorithm tuned here is not trivially broken on real logs.

The model, all in the local ENU frame of a made-up WGS84 datum (`LocalFrame`), one module per
concern (`building`, `route`, `motion`, `log_writer`):
- building: 2-3 floors 4 m apart, the same jittered, rotated corridor grid on each floor (some
  corridors removed), switchback stairs between floors (a stairs edge to a landing, then back);
- route: shortest paths on that graph between random targets, straight between nodes, a
  landmark (POSI) at every node reached, pauses at some of them (POSI on arrival and departure);
- walker: step-synchronous vertical bounce, forward surge, lateral sway; phone held in front of
  the chest, tilted 30-50 deg, with per-step wobble and hand tremor; a calibration phase of
  arbitrary phone motion and a static phase before the first landmark, like the real logs;
- sensors: accelerometer (specific force, bias, noise), gyroscope (body rate, bias, noise),
  AHRS (true attitude with a constant per-log yaw offset, slow drift and noise), magnetometer
  (Earth field + building disturbances, rotated into the phone), barometer (12 Pa per metre,
  drift, noise), WiFi (log-distance path loss, floor attenuation, spatially correlated
  shadowing shared by all logs of a building, fast fading, -95 dBm cut-off).

Every random draw comes from `numpy.random.SeedSequence(seed)`, and nothing reads the clock, so
one seed gives byte-identical files.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ipin_loc_nodes.sim.building import make_building
from ipin_loc_nodes.sim.log_writer import creation_date, simulate_log
from ipin_loc_nodes.sim.route import MIN_DURATION_S

__all__ = ['simulate']


def simulate(out_dir: Path, seed: int, n_train: int = 4, n_test: int = 1,
             duration_s: float = 200.0, route_repeats: int = 1) -> list[Path]:
    """Write `sim_train_XX.txt`, `sim_test_XX.txt` and `building.json` into out_dir; return the
    logfile paths (train first). Logs last about duration_s (landmarks end at a node).

    route_repeats 1: every walk, test walks included, has a route of its own (test walks on
    unseen routes). R > 1: like the real trials and their repetitions, consecutive training
    walks come in groups of R walkers on one route, and test walk j is one more repetition of
    group j's route (j modulo the number of groups), as the IPIN 2023 repetition03 logs repeat
    repetitions 01 and 02; a repetition takes as long as its walker needs for the route.
    """
    if n_train < 0 or n_test < 0 or n_train + n_test == 0:
        raise ValueError(f'need at least one log (got {n_train} train, {n_test} test)')
    if route_repeats < 1:
        raise ValueError(f'route_repeats must be at least 1 (got {route_repeats})')
    if duration_s < MIN_DURATION_S:
        raise ValueError(f'duration {duration_s:g} s is shorter than {MIN_DURATION_S:g} s: the '
                         'calibration phase alone takes 40-80 s')
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    streams = np.random.SeedSequence(seed).spawn(1 + n_train + n_test)
    building = make_building(np.random.default_rng(streams[0]))
    names = [f'sim_train_{i + 1:02d}.txt' for i in range(n_train)]
    names += [f'sim_test_{i + 1:02d}.txt' for i in range(n_test)]
    group = _route_groups(n_train, n_test, route_repeats)
    paths, routes = [], {}
    for index, (name, stream) in enumerate(zip(names, streams[1:])):
        text, route = simulate_log(building, np.random.default_rng(stream),
                                   creation_date(seed, index), duration_s,
                                   follow=routes.get(group[index]))
        routes.setdefault(group[index], route)
        path = out_dir / name
        path.write_text(text, encoding='utf-8')
        paths.append(path)
    info = building.to_dict()
    info['seed'] = seed
    info['logs'] = {'train': names[:n_train], 'test': names[n_train:]}
    if route_repeats > 1:
        info['routes'] = {name: g for name, g in zip(names, group)}
    (out_dir / 'building.json').write_text(json.dumps(info, indent=1) + '\n', encoding='utf-8')
    return paths


def _route_groups(n_train: int, n_test: int, route_repeats: int) -> list[int]:
    """The route index of every log (train first): each walk its own route when route_repeats
    is 1, else training walks in groups of route_repeats and test walk j on group j's route."""
    if route_repeats == 1 or n_train == 0:
        return list(range(n_train + n_test))
    n_groups = -(-n_train // route_repeats)
    return [i // route_repeats for i in range(n_train)] + [j % n_groups for j in range(n_test)]
