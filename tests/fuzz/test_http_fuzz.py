"""Hostile HTTP both ways (issue 19): the test EvaalAPI server answers every request (bad, lying
or missing Content-Length, bodies over the limit, slow clients, non-finite positions) and no
request wedges a trial; the client ends every server misbehaviour (423 forever, redirect loops,
replies cut short, inf in a state line, huge answers) in one EvaalError line, and a POST whose
reply was lost is recorded once."""

from __future__ import annotations

import socket
import time

import pytest
from corpus.badfiles import ScriptedServer, reply
from fuzz.hostile import both, number_texts, separators
from hypothesis import strategies as st

from ipin_loc_nodes.evaal import client as client_module
from ipin_loc_nodes.evaal import server as server_module
from ipin_loc_nodes.evaal.client import EvaalClient, EvaalError, Finished
from ipin_loc_nodes.evaal.protocol import Position, parse_state
from ipin_loc_nodes.evaal.server import EvaalServer, TrialConfig

INIPOS = '10.422057,43.718278,1'
POS = Position(10.4221, 43.7183, 1)
LINES = [f'ACCE;{5 + i * 0.2:.3f};{100 + i:.3f};0.1;9.8;0.2;3' for i in range(20)]


@pytest.fixture
def server(monkeypatch):
    monkeypatch.setattr(server_module._Handler, 'timeout', 0.5)  # READ_TIMEOUT_S, shortened
    srv = EvaalServer([TrialConfig('t', LINES, INIPOS),
                       TrialConfig('off', LINES, INIPOS, V=0.0, S=3600.0, offline=True)])
    srv.serve_in_thread()
    yield srv
    srv.close()


def raw(srv, request: bytes, wait_s: float = 3.0) -> bytes:
    """Send bytes as they are; what comes back before the server closes or wait_s passes."""
    host, port = srv.server_address[:2]
    with socket.create_connection((host, port), timeout=wait_s) as sock:
        sock.sendall(request)
        data = b''
        try:
            while chunk := sock.recv(65536):
                data += chunk
                if b'\r\n\r\n' in data and _complete(data):
                    break
        except (TimeoutError, ConnectionResetError):
            pass
    return data


def _complete(data: bytes) -> bool:
    head, _, body = data.partition(b'\r\n\r\n')
    for line in head.split(b'\r\n'):
        if line.lower().startswith(b'content-length:'):
            return len(body) >= int(line.split(b':')[1])
    return True


def status(reply: bytes) -> int:
    return int(reply.split(b' ', 2)[1]) if reply.startswith(b'HTTP/') else 0


def state(srv, trial: str = 't'):
    return EvaalClient(srv.base_url, trial).state()


def test_a_non_finite_first_position_is_422_and_the_trial_still_not_started(server):
    """Main: the trial started and the call died unanswered (state: remaining -1.8e9)."""
    for position in ('1,2,inf', '1,2,nan', 'inf,2,0', '1,2,' + '9' * 400):
        reply = raw(server, f'GET /evaalapi/t/nextdata?position={position} HTTP/1.1\r\n'
                    'Host: x\r\n\r\n'.encode())
        assert status(reply) == 422, reply[:80]
    assert state(server).not_started
    client = EvaalClient(server.base_url, 't')
    assert client.nextdata() and client.nextdata(POS) and state(server).rem > 0


def test_a_non_finite_estimate_is_refused_with_an_answer(server):
    client = EvaalClient(server.base_url, 'off')
    client.nextdata_offline()
    body = b'1.0,1,2,inf\n2.0,1,2,3\n'
    reply = raw(server, b'POST /evaalapi/off/estimates HTTP/1.1\r\nHost: x\r\n'
                b'Content-Type: text/csv\r\nContent-Length: %d\r\n\r\n%s' % (len(body), body))
    assert status(reply) == 409 and b'1 accepted, 1 refused' in reply


@pytest.mark.parametrize('length, code', [('abc', 400), ('-1', 400), ('1.5', 400),
                                          ('99999999999999', 413), ('9' * 5000, 413),
                                          (None, 411)])
def test_bad_content_lengths_are_answered_at_once(server, length, code):
    header = '' if length is None else f'Content-Length: {length}\r\n'
    t0 = time.monotonic()
    reply = raw(server, f'POST /evaalapi/off/estimates HTTP/1.1\r\nHost: x\r\n{header}'
                '\r\n'.encode())
    assert status(reply) == code and time.monotonic() - t0 < 2.0  # main: blocked, MemoryError
    assert state(server, 'off').not_started


def test_connections_have_a_read_timeout():
    assert 0 < server_module._Handler.timeout <= 60  # main: None, a silent client held forever


def test_a_lying_or_slow_client_is_dropped_and_others_are_served(server):
    host, port = server.server_address[:2]
    liar = socket.create_connection((host, port))
    liar.sendall(b'POST /evaalapi/off/estimates HTTP/1.1\r\nHost: x\r\nContent-Length: 1000'
                 b'\r\nContent-Type: text/csv\r\n\r\n1.0,1,2,3\n')  # and then nothing
    slow = socket.create_connection((host, port))
    slow.sendall(b'GET /evaalapi/t/sta')  # a slowloris: never ends its request line
    assert state(server).not_started  # served meanwhile
    for sock in (liar, slow):
        sock.settimeout(3.0)
        assert sock.recv(100) == b''  # closed by the server after its read timeout
        sock.close()


def test_a_body_over_the_limit_is_413_unread(server, monkeypatch):
    monkeypatch.setattr(server_module, 'MAX_BODY_BYTES', 1000)
    reply = raw(server, b'POST /evaalapi/off/estimates HTTP/1.1\r\nHost: x\r\n'
                b'Content-Length: 5000\r\n\r\n' + b'1,2,3,4\n' * 10)
    assert status(reply) == 413


def test_many_query_fields_are_400(server):
    query = '&'.join(f'a{i}=1' for i in range(100))
    assert status(raw(server, f'GET /evaalapi/t/state?{query} HTTP/1.1\r\nHost: x\r\n'
                      '\r\n'.encode())) == 400


positions = st.one_of(st.sampled_from(['10.4,43.7,inf', '10.4,43.7,nan', 'inf,43.7,1']),
                      st.tuples(number_texts, number_texts, number_texts).map(','.join))
request_lines = st.tuples(
    st.sampled_from(['GET', 'POST', 'PUT', 'X', '']),
    st.sampled_from(['/evaalapi/t/nextdata', '/evaalapi/t/state', '/evaalapi/off/estimates',
                     '/evaalapi/t/', '/', '/evaalapi/../t/x', '*']),
    st.lists(st.tuples(st.sampled_from(['position', 'horizon', 'label', 'offline', 'x']),
                       st.one_of(positions, number_texts, st.text(max_size=10), separators)),
             max_size=4),
    st.one_of(st.none(), number_texts, st.sampled_from(['-1', 'abc', '0', '10'])),
    st.binary(max_size=64))


def _server_answers_or_closes(srv, line) -> None:
    method, path, args, length, body = line
    query = '&'.join(f'{k}={v}' for k, v in args).encode('utf-8', 'replace')
    head = f'{method} '.encode() + path.encode() + b'?' + query + b' HTTP/1.1\r\nHost: x\r\n'
    if length is not None:
        head += f'Content-Length: {length[:40]}\r\n'.encode()
    reply = raw(srv, head + b'\r\n' + body, wait_s=2.0)
    # An answer, or a closed connection (a request line the stdlib cannot parse gets its
    # HTTP/0.9 error page).
    assert reply == b'' or reply.startswith(b'HTTP/1.') or b'Error code' in reply
    assert status(reply) != 500, reply[:200]
    for trial in ('t', 'off'):  # whatever happened, the trials still answer sanely
        line = parse_state(EvaalClient(srv.base_url, trial).session.get(
            f'{srv.base_url}{trial}/state', timeout=5).text)
        assert line.rem > -100, line  # main: a trial started by a bad call, rem -1.8e9
        srv.trials[trial].reset()


nextdata_args = st.lists(st.tuples(st.sampled_from(['position', 'horizon', 'label']),
                                   st.one_of(positions, number_texts)), min_size=1, max_size=3)


def test_fuzzed_nextdata_calls_never_wedge_a_trial(server):
    both(lambda args: _server_answers_or_closes(server, ('GET', '/evaalapi/t/nextdata', args,
                                                         None, b'')), nextdata_args)[0]()


@pytest.mark.fuzz
def test_fuzzed_nextdata_calls_never_wedge_a_trial_long(server):
    both(lambda args: _server_answers_or_closes(server, ('GET', '/evaalapi/t/nextdata', args,
                                                         None, b'')), nextdata_args)[1]()


def test_fuzzed_requests_always_get_an_answer(server):
    both(lambda line: _server_answers_or_closes(server, line), request_lines)[0]()


@pytest.mark.fuzz
def test_fuzzed_requests_always_get_an_answer_long(server):
    both(lambda line: _server_answers_or_closes(server, line), request_lines)[1]()


# ----------------------------------------------------------------------------- the client


def test_423_forever_is_one_error_not_a_hang(monkeypatch):
    monkeypatch.setattr(client_module, 'MAX_TOO_FAST', 5)
    monkeypatch.setattr(client_module, 'TOO_FAST_WAIT_S', 0.0)
    with ScriptedServer(lambda h: reply(h, 423, b'Too fast')) as srv:
        with pytest.raises(EvaalError, match='still 423 .* after 5 waits'):
            EvaalClient(srv.base_url, 't').nextdata()


def test_a_redirect_loop_is_one_error():
    loop = {'Location': '/evaalapi/t/state', 'Content-Length': '0'}
    with ScriptedServer(lambda h: reply(h, 302, b'', loop)) as srv:
        with pytest.raises(EvaalError, match='TooManyRedirects'):
            EvaalClient(srv.base_url, 't').state()


def test_a_reply_cut_short_is_retried_then_one_error():
    calls = []

    def cut(h) -> None:
        calls.append(1)
        reply(h, 200, b'5\r\nabc', {'Transfer-Encoding': 'chunked'})  # and close mid-chunk
        h.close_connection = True
    with ScriptedServer(cut) as srv:
        client = EvaalClient(srv.base_url, 't', retries=2, backoff_s=0.0)
        with pytest.raises(EvaalError, match='no answer after 3 tries .ChunkedEncodingError'):
            client.state()
    assert len(calls) == 3


@pytest.mark.parametrize('line', ['0.000,-1.000,3.000,15.000,0.000,0.000,0.000,1,2,inf',
                                  '0.000,-1.000,3.000,15.000,0.000,0.000,0.000,1,2,nan',
                                  'inf,-1.000,3.000,15.000,0,0,0,1,2,0',
                                  '9' * 5000 + ',1,1,1,1,1,1,1,2,3', 'garbage', ''])
def test_a_state_line_with_inf_is_an_error_line(line):
    with ScriptedServer(lambda h: reply(h, 200, line.encode())) as srv:
        try:
            state_ = EvaalClient(srv.base_url, 't').state()
        except EvaalError as exc:
            assert '\n' not in str(exc)
            return
    with pytest.raises(ValueError):  # ProtocolError: the position of the line
        _ = state_.position


def test_a_huge_answer_is_one_error(monkeypatch):
    monkeypatch.setattr(client_module, 'MAX_ANSWER_BYTES', 1 << 20)
    with ScriptedServer(lambda h: reply(h, 200, b'x' * (4 << 20))) as srv:
        with pytest.raises(EvaalError, match='answer of more than'):
            EvaalClient(srv.base_url, 't').nextdata_offline()


def test_an_estimates_post_whose_reply_is_lost_is_recorded_once(server):
    client = EvaalClient(server.base_url, 'off', backoff_s=0.01)
    client.nextdata_offline()
    server.drop_replies = {server.requests + 1}  # the POST is recorded, its reply lost
    answer = client.post_estimates([(5.0, POS), (5.5, POS)])
    assert client.retried == 1 and 'recorded' in answer
    assert [e[0] for e in client.estimates()] == [5.0, 5.5]  # main: 5.0, 5.5, 5.0, 5.5
    assert isinstance(client.nextdata_offline(), Finished)


answers = st.tuples(st.sampled_from([200, 201, 301, 400, 404, 405, 409, 422, 423, 500, 503]),
                    st.one_of(number_texts, st.text(max_size=60), separators,
                              st.sampled_from([INIPOS, '1,2,3,4,5,6,7,8'])).map(
                        lambda t: t.encode('utf-8', 'replace')))


def _client_fails_in_one_line(srv, scripted, answer) -> None:
    scripted[:] = [answer]
    client = EvaalClient(srv.base_url, 't', retries=0)
    for call in (client.state, client.nextdata, client.nextdata_offline, client.estimates,
                 lambda: client.post_estimates([(1.0, POS)])):
        try:
            call()
        except EvaalError as exc:
            assert '\n' not in str(exc)


def _fuzz_client(which: int, monkeypatch) -> None:
    monkeypatch.setattr(client_module, 'MAX_TOO_FAST', 2)
    monkeypatch.setattr(client_module, 'TOO_FAST_WAIT_S', 0.0)
    scripted = [(200, b'')]

    def answer(h) -> None:
        code, body = scripted[0]
        headers = {'Content-Length': str(len(body))}
        if code == 301:
            headers['Location'] = h.path
        reply(h, code, body, headers)
    with ScriptedServer(answer) as srv:
        both(lambda a: _client_fails_in_one_line(srv, scripted, a), answers)[which]()


def test_fuzzed_answers_end_in_one_line(monkeypatch):
    _fuzz_client(0, monkeypatch)


@pytest.mark.fuzz
def test_fuzzed_answers_end_in_one_line_long(monkeypatch):
    _fuzz_client(1, monkeypatch)
