"""Shared test fixtures: real-data location, ROS isolation, synthetic data."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = Path(os.environ.get('IPIN_DATA', REPO.parent / 'shared' / 'data' / 'ipin2023'))
REAL_LOGS = REAL_DATA / 'logfiles'

_domain_counter = itertools.count()


def real_logs_available() -> bool:
    return REAL_LOGS.is_dir() and any(REAL_LOGS.glob('*.txt'))


@pytest.fixture
def real_logs_dir() -> Path:
    if not real_logs_available():
        pytest.skip(f'real IPIN 2023 logs not found at {REAL_LOGS} (set IPIN_DATA to use them)')
    return REAL_LOGS


def unique_domain_id() -> int:
    """A ROS_DOMAIN_ID for one test graph: distinct per process and per call (1..101)."""
    return 1 + (os.getpid() * 7 + next(_domain_counter) * 13) % 101


@pytest.fixture
def ros_env(monkeypatch) -> dict:
    """Environment for a private ROS graph on localhost; also applied to this process."""
    env = {'ROS_DOMAIN_ID': str(unique_domain_id()), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    return {**os.environ, **env}
