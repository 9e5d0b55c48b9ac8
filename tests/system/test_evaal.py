"""`ipin-loc evaal` end to end: the five-node graph against the test EvaalAPI server serving a
simulated log (online at --max, offline, a slow client's timeout, an unusable server)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ipin_loc_msgs_py import topics

from ipin_loc_nodes.bag.reader import read_summary
from ipin_loc_nodes.data.estimates import read_est_csv, write_est_csv
from ipin_loc_nodes.data.getsensordata import parse_logfile
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.evaal.protocol import parse_position
from ipin_loc_nodes.evaal.server import EvaalServer, trial_from_log
from ipin_loc_nodes.evaal.session import EvaalTimeout, run_evaal
from ipin_loc_nodes.offline.evaluation import score_log
from ipin_loc_nodes.offline.pipeline import Localizer, run_batch

IPIN_LOC = str(Path(sys.executable).with_name('ipin-loc'))


@pytest.fixture(scope='module')
def test_log(sim_dir) -> Path:
    return sim_dir / 'sim_test_01.txt'


@pytest.fixture
def server(test_log):
    # A slack no load on a test machine can use up: this trial cannot time out.
    trial = trial_from_log(test_log, V=3, S=3600)
    offline = trial_from_log(test_log, name='sim_offline', V=0, S=600, offline=True)
    slow = trial_from_log(test_log, name='sim_slow', V=1, S=1.0)
    server = EvaalServer([trial, offline, slow]).serve_in_thread()
    yield server
    server.close()


def evaal_args(server, trial, model, tmp_path, ros_env, **kw) -> SimpleNamespace:
    args = dict(server=server.base_url, trial=trial, model=str(model), rate=None,
                horizon=0.5, offline=False, out=tmp_path / f'{trial}.csv', record=None,
                quiet=True, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    return SimpleNamespace(**{**args, **kw})


def p75(log: Path, est: Path) -> float:
    return float(np.percentile(score_log(parse_logfile(log), read_est_csv(est)).errors, 75))


def test_online_at_max_is_causal_and_scores_like_batch(ros_env, server, test_log,
                                                         tiny_bundle, tmp_path):
    model = Model.load(tiny_bundle)
    args = evaal_args(server, 'sim_test_01', tiny_bundle, tmp_path, ros_env)
    result = run_evaal(args, model)
    trial = server.trials['sim_test_01']
    assert trial.state == 'finished'
    # The server holds the initial position and one estimate per call after the first, the
    # one sent with the finishing call (405) included; the client sent exactly those.
    sent = result.estimates
    assert [round(e.pts, 3) for e in trial.est] == [round(t, 3) for t, _ in sent]
    assert trial.est[0].pos == trial.config.inipos
    assert len(sent) == trial.calls + 1 > 200
    first = parse_position(trial.est[1].pos)  # before any row: the initial position
    assert first == parse_position(trial.config.inipos)
    # Causal: each estimate came from lines stamped before its trial time.
    assert len(result.max_input_stamp) == len(sent) - 1
    assert all(stamp < t for stamp, (t, _) in zip(result.max_input_stamp, sent[1:]))
    assert result.late == 0 and result.retries == 0 and result.lines_skipped == 0
    assert result.min_slack_s > 3000  # V = 3 at --max: the slack stays near S
    batch = tmp_path / 'batch.csv'
    write_est_csv(batch, run_batch(Localizer.from_model(model),
                                   parse_logfile(test_log)).estimates)
    online, offline_p75 = p75(test_log, args.out), p75(test_log, batch)
    assert abs(online - offline_p75) < 1.0, (online, offline_p75)


def test_offline_posts_the_batch_track_of_the_served_lines(ros_env, server, tiny_bundle,
                                                           tmp_path):
    model = Model.load(tiny_bundle)
    args = evaal_args(server, 'sim_offline', tiny_bundle, tmp_path, ros_env, offline=True,
                      record=tmp_path / 'poses.mcap')
    result = run_evaal(args, model)
    trial = server.trials['sim_offline']
    assert trial.state == 'finished' and len(trial.est) == len(result.estimates) > 200
    recorded = read_summary(args.record)
    assert recorded.topics[topics.PROJECTED_POSE].message_count == len(result.estimates)
    # The batch path on exactly what the server served (its initial position at its first
    # line) gives the same rows.
    served = tmp_path / 'served.txt'
    pos = parse_position(trial.config.inipos)
    posi = f'POSI;{trial.stamps[0]!r};1;{pos.lat!r};{pos.lon!r};{pos.floor};0'
    served.write_text('\n'.join([posi, *trial.config.lines]) + '\n')
    batch = run_batch(Localizer.from_model(model), parse_logfile(served)).estimates
    got = read_est_csv(args.out)
    assert np.array_equal(got.t, batch.t) and np.array_equal(got.floor, batch.floor)
    assert float(np.max(np.hypot(got.x - batch.x, got.y - batch.y))) < 1e-6


def test_a_slow_client_loses_the_trial_by_timeout(ros_env, server, tiny_bundle, tmp_path):
    def slow(k: int, t: float | None) -> None:
        if k == 4:
            time.sleep(2.0)  # 1.5 s slower than the horizon: more than the slack S = 1 s

    args = evaal_args(server, 'sim_slow', tiny_bundle, tmp_path, ros_env,
                      before_request=slow)
    with pytest.raises(EvaalTimeout, match='ended by timeout'):
        run_evaal(args, Model.load(tiny_bundle))
    assert server.trials['sim_slow'].state == 'timeout'


def test_an_unusable_server_exits_with_one_line(tiny_bundle, tmp_path):
    proc = subprocess.run([IPIN_LOC, 'evaal', '--server', 'http://127.0.0.1:9/evaalapi/',
                           '--trial', 'x', '--model', str(tiny_bundle), '--max'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'no answer after' in lines[0], proc.stderr
