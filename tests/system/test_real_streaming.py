"""On a real IPIN 2023 log: the graph's EST.csv equals `run --batch` at --max, --rate 10, 1 (90 s).

Skipped without the shared data. The model is trained briefly on two real logs (a test may
train only tiny models); the comparison is about the graph losing or reordering nothing on real
sensor timing (gyro/accel jitter, 6-10 Hz barometer, WiFi every ~4 s), not about accuracy.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ipin_loc_nodes.cli import main
from ipin_loc_nodes.data.estimates import Estimates, read_est_csv
from ipin_loc_nodes.offline.training import TrainConfig, load_logs, train_bundle


@pytest.fixture(scope='module')
def real_bundle(real_logs_dir, tmp_path_factory):
    logs = load_logs([real_logs_dir / 'IPIN2023_T3_TrainingTrial27_repetition01.txt',
                      real_logs_dir / 'IPIN2023_T3_TrainingTrial27_repetition02.txt'],
                     progress=lambda _m: None)
    out = tmp_path_factory.mktemp('real_model') / 'bundle'
    return train_bundle(logs, out, TrainConfig(pdr_arch='cnn', pdr_epochs=2, wifi_max_epochs=40),
                        progress=lambda _m: None)


@pytest.fixture(scope='module')
def real_batch_csv(real_logs_dir, real_bundle, tmp_path_factory):
    out = tmp_path_factory.mktemp('real_batch') / 'batch.csv'
    assert main(['run', '--model', str(real_bundle), '--log', str(real_logs_dir / TEST_LOG),
                 '--out', str(out), '--batch']) == 0
    return out


TEST_LOG = 'IPIN2023_T3_TrainingTrial27_repetition03.txt'  # the shortest log (147 s)


# At the pace of the phone (--rate 1) the first 90 s of the log (its first landmark, the start,
# at 60.6 s): the rows of that stretch equal the batch rows of the whole log (the track is
# causal), without waiting 147 s for it.
@pytest.mark.parametrize('speed', [['--max'], ['--rate', '10'],
                                   ['--rate', '1', '--duration', '90']],
                         ids=['max', 'rate10', 'rate1'])
def test_real_log_streaming_equals_batch(speed, real_bundle, real_batch_csv, real_logs_dir,
                                         ros_env, tmp_path):
    log = real_logs_dir / TEST_LOG
    batch, graph = real_batch_csv, tmp_path / 'graph.csv'
    assert main(['run', '--model', str(real_bundle), '--log', str(log), '--out', str(graph),
                 *speed, '--quiet', '--domain-id', ros_env['ROS_DOMAIN_ID']]) == 0
    a, b = read_est_csv(batch), read_est_csv(graph)
    if '--duration' in speed:
        assert 50 < len(b) < len(a) - 100  # 29 s of rows, from the first landmark on
        a = Estimates(*(getattr(a, f.name)[:len(b)] for f in dataclasses.fields(a)))
    assert len(a) == len(b) > 50
    assert np.array_equal(a.t, b.t) and np.array_equal(a.floor, b.floor)
    assert float(np.max(np.hypot(a.x - b.x, a.y - b.y))) <= 1e-6
