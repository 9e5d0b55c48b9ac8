"""Shared test fixtures: real-data location, ROS isolation, synthetic data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = Path(os.environ.get('IPIN_DATA', REPO.parent / 'shared' / 'data' / 'ipin2023'))
REAL_LOGS = REAL_DATA / 'logfiles'


def real_logs_available() -> bool:
    return REAL_LOGS.is_dir() and any(REAL_LOGS.glob('*.txt'))


@pytest.fixture
def real_logs_dir() -> Path:
    if not real_logs_available():
        pytest.skip(f'real IPIN 2023 logs not found at {REAL_LOGS} (set IPIN_DATA to use them)')
    return REAL_LOGS


@pytest.fixture
def ros_env(monkeypatch) -> dict:
    """Environment for a private ROS graph on localhost; also applied to this process. Its
    ROS_DOMAIN_ID is leased for the test, so that no other ipin-loc graph here (a demo, a
    benchmark, another test run) picks it meanwhile."""
    from ipin_loc_nodes.domain_lease import lease_domain

    with lease_domain() as lease:
        env = {'ROS_DOMAIN_ID': str(lease.id), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        yield {**os.environ, **env}


def _fallback_log_text(duration_s: float = 110.0) -> str:
    """A plain GetSensorData text (all sensor tags, 27 scans, 5 landmarks) without the simulator."""
    import numpy as np

    rng = np.random.default_rng(7)
    rows = []
    for tag, hz in (('ACCE', 50), ('GYRO', 100), ('MAGN', 50), ('AHRS', 50), ('PRES', 10)):
        for t in np.arange(0.05, duration_s, 1.0 / hz) + rng.uniform(0, 1e-3):
            v = rng.normal(size=3)
            if tag == 'AHRS':
                q = 0.3 * rng.normal(size=3)
                fields = f'{v[0]:.4f};{v[1]:.4f};{v[2]:.4f};{q[0]:.6f};{q[1]:.6f};{q[2]:.6f}'
            elif tag == 'PRES':
                fields = f'{1000 + v[0]:.4f}'
            elif tag == 'MAGN':  # uT, Earth-field magnitude
                fields = f'{30 * v[0]:.2f};{30 * v[1]:.2f};{30 * v[2]:.2f}'
            else:
                fields = f'{v[0]:.5f};{v[1]:.5f};{v[2] + 9.8 * (tag == "ACCE"):.5f}'
            rows.append((round(t, 4), f'{tag};{t:.4f};{t + 900:.4f};{fields};3'))
    for t in np.arange(2.0, duration_s, 4.0):
        for k in range(5):
            rows.append((round(t, 3), f'WIFI;{t:.3f};{t + 900:.4f};SSID_{k};20:23:00:00:00:{k:02x};'
                                      f'2437;{int(rng.uniform(-90, -40))}'))
    for k, t in enumerate(np.linspace(60.0, 108.0, 5)):
        rows.append((t, f'POSI;{t:.4f};{k + 1};{35.95 + 1e-4 * k:.9f};4.517;{k % 2};1'))
    rows.sort(key=lambda r: r[0])
    header = ['% LogFile created by the test fallback', '% Manufacturer: test', '% Model: TEST']
    return '\n'.join(header + [line for _, line in rows]) + '\n'


@pytest.fixture(scope='session')
def sim_logfile(tmp_path_factory) -> Path:
    """One ~110 s GetSensorData log with 5 landmarks shared by the I/O tests: from the simulator
    (seed 7) when it is installed, else a plain synthetic text."""
    out_dir = tmp_path_factory.mktemp('sim')
    try:
        from ipin_loc_nodes.core.simulator import simulate
    except ImportError:
        path = out_dir / 'sim_train_01.txt'
        path.write_text(_fallback_log_text(), encoding='utf-8')
        return path
    return simulate(out_dir, seed=7, n_train=1, n_test=0, duration_s=100.0)[0]


@pytest.fixture(scope='session')
def sim_dir(tmp_path_factory) -> Path:
    """A small simulated building: 4 training logs and 1 test log (seed 3)."""
    from ipin_loc_nodes.core.simulator import simulate

    out = tmp_path_factory.mktemp('sim')
    simulate(out, seed=3, n_train=4, n_test=1)
    return out


@pytest.fixture(scope='session')
def tiny_bundle(sim_dir, tmp_path_factory) -> Path:
    """A model bundle trained briefly on sim_dir's training logs (tiny epochs: for tests)."""
    from ipin_loc_nodes.core.training import TrainConfig, find_logs, load_logs, train_bundle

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
