"""Shared test fixtures: real-data location, ROS isolation, synthetic data.

Tests live in tiers: unit/ (pure code, no ROS process), bag/ (MCAP files, the player),
nodes/ (one node process each), system/ (commands and the whole graph). Markers say what a
test needs: `ros` (starts ROS 2 processes), `real_data` (the IPIN 2023 logs). The ROS tests
share ros_harness.py.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ipin_loc_nodes.offline.training import TrainConfig, find_logs, load_logs, train_bundle
from ipin_loc_nodes.runtime.dds_profile import use_profile
from ipin_loc_nodes.runtime.domain_lease import lease_domain
from ipin_loc_nodes.sim import simulate

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = Path(os.environ.get('IPIN_DATA', REPO.parent / 'shared' / 'data' / 'ipin2023'))
REAL_LOGS = REAL_DATA / 'logfiles'


def real_logs_available() -> bool:
    return REAL_LOGS.is_dir() and any(REAL_LOGS.glob('*.txt'))


def pytest_collection_modifyitems(items) -> None:
    """Markers from what a test uses: a private ROS graph (ros_env) -> `ros`, the real logs
    (real_logs_dir) -> `real_data`; `-m 'not ros'` then runs the pure tiers alone."""
    for item in items:
        names = getattr(item, 'fixturenames', ())
        if 'ros_env' in names:
            item.add_marker(pytest.mark.ros)
        if 'real_logs_dir' in names:
            item.add_marker(pytest.mark.real_data)


@pytest.fixture(scope='session')
def real_logs_dir() -> Path:
    if not real_logs_available():
        pytest.skip(f'real IPIN 2023 logs not found at {REAL_LOGS} (set IPIN_DATA to use them)')
    return REAL_LOGS


@pytest.fixture
def ros_env(monkeypatch) -> dict:
    """Environment for a private ROS graph on localhost; also applied to this process. Its
    ROS_DOMAIN_ID is leased for the test, so that no other ipin-loc graph here (a demo, a
    benchmark, another test run) picks it meanwhile."""
    with lease_domain() as lease:
        env = {'ROS_DOMAIN_ID': str(lease.id), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
               **use_profile({})}
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        yield {**os.environ, **env}


@pytest.fixture(scope='session')
def sim_logfile(tmp_path_factory) -> Path:
    """One ~100 s simulated GetSensorData log with landmarks (seed 7), for the I/O tests."""
    return simulate(tmp_path_factory.mktemp('sim'), seed=7, n_train=1, n_test=0,
                    duration_s=100.0)[0]


@pytest.fixture(scope='session')
def sim_dir(tmp_path_factory) -> Path:
    """A small simulated building: 4 training logs and 1 test log (seed 3)."""
    out = tmp_path_factory.mktemp('sim')
    simulate(out, seed=3, n_train=4, n_test=1)
    return out


@pytest.fixture(scope='session')
def tiny_bundle(sim_dir, tmp_path_factory) -> Path:
    """A model bundle trained briefly on sim_dir's training logs (tiny epochs: for tests)."""
    logs = load_logs([p for p in find_logs([sim_dir]) if 'train' in p.name],
                     progress=lambda _m: None)
    out = tmp_path_factory.mktemp('model') / 'bundle'
    return train_bundle(logs, out,
                        TrainConfig(pdr_arch='cnn', pdr_epochs=4, wifi_max_epochs=80),
                        progress=lambda _m: None)


@pytest.fixture(scope='session')
def other_building_log(sim_dir, tmp_path_factory) -> Path:
    """sim_dir's test log with every landmark moved 0.05 degree north (5.6 km): a log of
    another building than any model trained on sim_dir."""
    src = sim_dir / 'sim_test_01.txt'
    lines = []
    for line in src.read_text(encoding='utf-8').splitlines():
        if line.startswith('POSI;'):
            f = line.split(';')
            f[3] = f'{float(f[3]) + 0.05:.12f}'
            line = ';'.join(f)
        lines.append(line)
    out = tmp_path_factory.mktemp('elsewhere') / 'sim_test_elsewhere.txt'
    out.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return out
