"""The EvaalAPI client against the test server over localhost: every status of the protocol,
the timeout rule, retries by label, a killed and a restarted server (no ROS)."""

from __future__ import annotations

import time

import pytest
import requests

from ipin_loc_nodes.evaal.client import EvaalClient, EvaalError, Finished
from ipin_loc_nodes.evaal.protocol import Position, line_timestamp, parse_state
from ipin_loc_nodes.evaal.server import EvaalServer, TrialConfig, trial_from_log

INIPOS = '10.422057,43.718278,1'
POS = Position(10.4221, 43.7183, 1)


def lines(n: int = 10, step: float = 0.2, t0: float = 5.0) -> list[str]:
    return [f'ACCE;{t0 + i * step:.3f};{100 + i:.3f};0.1;9.8;0.2;3' for i in range(n)]


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def serve():
    servers = []

    def start(*trials, clock=time.time):
        server = EvaalServer(trials, clock=clock).serve_in_thread()
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.close()


def test_online_trial_from_start_to_the_405_finish(serve):
    server = serve(TrialConfig('t', lines(), INIPOS, V=3, S=15))
    client = EvaalClient(server.base_url, 't')
    state = client.state()
    assert state.not_started and state.position == parse_state(f'0,-1,3,15,0,0,0,{INIPOS}'
                                                                 ).position
    first = client.nextdata(POS)  # ignored: the initial time has the initial position
    assert [line_timestamp(x) for x in first.splitlines()] == [5.0, 5.2, 5.4]
    chunks = [first]
    while not isinstance(answer := client.nextdata(POS), Finished):
        chunks.append(answer)
    assert ''.join(chunks).splitlines() == lines()  # every line once, in order
    assert not answer.timed_out and answer.state.finished
    estimates = client.estimates()
    # The initial estimate, one per call after the first, the finishing call's included.
    assert [e[0] for e in estimates] == [5.0, 5.5, 6.0, 6.5, 7.0]
    assert estimates[0][4] == INIPOS and {e[4] for e in estimates[1:]} == {POS.to_text()}
    again = client.nextdata(POS)
    assert isinstance(again, Finished) and len(client.estimates()) == 5  # nothing recorded


def test_each_call_may_pass_its_own_horizon(serve):
    """The aligned second call of `ipin-loc evaal` (causal.aligned_horizon): the trial time
    moves by each call's horizon, to the microsecond, and the estimates are recorded then."""
    stamps = (5.0, 5.3, 6.623455, 6.623457, 7.0)
    data = [f'ACCE;{t:.6f};{100 + i:.3f};0.1;9.8;0.2;3' for i, t in enumerate(stamps)]
    server = serve(TrialConfig('t', data, INIPOS, V=3, S=15))
    client = EvaalClient(server.base_url, 't')
    assert client.nextdata(horizon=0.5).splitlines() == data[:2]
    assert client.nextdata(POS, horizon=1.123456).splitlines() == data[2:3]  # to 6.623456
    assert client.nextdata(POS, horizon=0.5).splitlines() == data[3:]
    client.nextdata(POS)
    assert [e[0] for e in client.estimates()] == pytest.approx([5.0, 5.5, 6.623, 7.123])


def test_bad_parameters_are_422_and_change_nothing(serve):
    server = serve(TrialConfig('t', lines(), INIPOS))
    client = EvaalClient(server.base_url, 't')
    client.nextdata()
    url = client.url('nextdata')
    for params in ({'horizon': 'x'}, {'horizon': '-1'}, {'position': '1,2'},
                   {'offline': ''}):
        assert requests.get(url, params=params, timeout=5).status_code == 422
    assert client.state().trialts == 5.5
    with pytest.raises(EvaalError, match='422'):
        client.nextdata(horizon=float('inf'))
    assert requests.get(server.base_url + 'nope/state', timeout=5).status_code == 404
    with pytest.raises(EvaalError, match="404, no such trial 'nope'"):
        EvaalClient(server.base_url, 'nope').state()


def test_the_timeout_rule_ends_a_slow_client_with_405(serve):
    clock = FakeClock()
    server = serve(TrialConfig('t', lines(40), INIPOS, V=1, S=2), clock=clock)
    client = EvaalClient(server.base_url, 't')
    client.nextdata()
    clock.now += 1.5  # 1 s slower than the 0.5 s of the horizon: slack 2 -> 1
    assert isinstance(client.nextdata(POS), str)
    assert client.state().rem == pytest.approx(0.5 + 1.0 - 0.0, abs=1e-3)  # p + V*h + s - c
    clock.now += 2.0  # slack 1 + 0.5 - 2 < 0
    answer = client.nextdata(POS)
    assert isinstance(answer, Finished) and answer.timed_out
    assert answer.state.rem == pytest.approx(-0.5)
    assert len(client.estimates()) == 2  # the late estimate is not recorded


def test_a_scoring_trial_asked_too_fast_answers_423_and_the_client_waits(serve):
    server = serve(TrialConfig('t', lines(), INIPOS, V=3, S=15, reloadable=False))
    client = EvaalClient(server.base_url, 't')
    client.nextdata()
    raw = requests.get(client.url('nextdata'), params={'horizon': '0.5'}, timeout=5)
    assert raw.status_code == 423
    assert client.state().trialts == 5.5  # nothing changed
    assert isinstance(client.nextdata(POS), str)  # waited out the 423s, then served
    assert client.too_fast >= 1
    assert requests.get(client.url('reload'), timeout=5).status_code == 422


def test_a_lost_reply_is_asked_again_with_the_same_label(serve):
    server = serve(TrialConfig('t', lines(), INIPOS))
    client = EvaalClient(server.base_url, 't', backoff_s=0.01)
    client.nextdata()
    server.drop_replies = {server.requests + 1}  # the next call is served, its reply lost
    second = client.nextdata(POS)
    assert client.retried == 1
    assert [line_timestamp(x) for x in second.splitlines()] == [5.6, 5.8]  # not skipped
    assert client.state().trialts == 6.0
    assert [e[0] for e in client.estimates()] == [5.0, 5.5]  # recorded once
    label = {'label': 'same', 'horizon': '0.5'}
    a = requests.get(client.url('nextdata'), params=label, timeout=5).text
    b = requests.get(client.url('nextdata'), params=label, timeout=5).text
    assert a == b and client.state().trialts == 6.5


def test_a_killed_server_ends_the_client_with_one_line(serve):
    server = serve(TrialConfig('t', lines(), INIPOS))
    client = EvaalClient(server.base_url, 't', retries=2, backoff_s=0.01)
    client.nextdata()
    server.close()
    with pytest.raises(EvaalError) as err:
        client.nextdata(POS)
    assert 'no answer after 3 tries' in str(err.value) and '\n' not in str(err.value)
    assert client.retried == 2


def test_a_server_restarted_mid_trial_is_reported(serve):
    server = serve(TrialConfig('t', lines(40), INIPOS))
    client = EvaalClient(server.base_url, 't', backoff_s=0.01)
    for _ in range(4):
        client.nextdata(POS)
    port = server.server_address[1]
    server.close()
    restarted = EvaalServer([TrialConfig('t', lines(40), INIPOS)],
                            port=port).serve_in_thread()
    try:
        restarted.drop_replies = {1}  # the first call after the restart loses its reply
        with pytest.raises(EvaalError, match='server restarted mid-trial'):
            client.nextdata(POS)
    finally:
        restarted.close()


def test_offline_trial_posts_estimates(serve):
    server = serve(TrialConfig('t', lines(), INIPOS, V=0, S=60, offline=True))
    client = EvaalClient(server.base_url, 't')
    state = client.state()
    assert state.not_started and state.offline
    assert client.nextdata_offline().splitlines() == lines()
    assert requests.get(client.url('nextdata'), params={'horizon': '1', 'offline': ''},
                        timeout=5).status_code == 422
    assert client.post_estimates([(5.0, POS), (5.5, POS)]) == '2 estimates accepted'
    url, csv = client.url('estimates'), {'Content-Type': 'text/csv; charset=us-ascii'}
    partly = requests.post(url, data=b'6.0,10.1,43.2,1\n6.5,bad\n', headers=csv, timeout=5)
    assert partly.status_code == 409 and '1 accepted, 1 refused' in partly.text
    assert requests.post(url, data='6.0,10.1,43.2,1\n'.encode('utf-16'), headers=csv,
                         timeout=5).status_code == 400
    assert [e[0] for e in client.estimates()] == [5.0, 5.5, 6.0]
    finish = client.nextdata_offline()
    assert isinstance(finish, Finished) and not finish.timed_out
    assert requests.post(url, data=b'7.0,10.1,43.2,1\n', headers=csv,
                         timeout=5).status_code == 405


def test_a_log_becomes_a_trial_from_its_first_landmark(tmp_path, serve):
    log = tmp_path / 'log.txt'
    log.write_bytes('% header\nACCE;1.0;1;0;0;9.8;3\nPOSI;2.0;1;43.7;10.4;1;0\n'
                    'ACCE;2.0;2;0;0;9.8;3\nWIFI;2.5;3;caf\u00e9;aa:bb;2412;-70\n'
                    'POSI;3.0;2;43.8;10.5;1;0\nACCE;3.5;4;0;0;9.8;3\n'.encode())
    trial = trial_from_log(log, V=3, S=15)
    assert trial.inipos == '10.400000000,43.700000000,1'
    assert trial.lines == ['ACCE;2.0;2;0;0;9.8;3', 'WIFI;2.5;3;caf?;aa:bb;2412;-70',
                           'ACCE;3.5;4;0;0;9.8;3']
    server = serve(trial)
    body = EvaalClient(server.base_url, 'log').nextdata(horizon=10)
    assert body.isascii() and body.splitlines() == trial.lines
