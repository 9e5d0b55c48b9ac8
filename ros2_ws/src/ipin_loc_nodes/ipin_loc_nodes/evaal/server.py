"""A test EvaalAPI server, written from the protocol's public description (issue 10).

Serves trials under BASE = http://HOST:PORT/evaalapi/ with the standard library's threaded
HTTP server: `GET TRIAL/state`, `GET TRIAL/nextdata?position=&horizon=&label=` (online),
`GET TRIAL/nextdata?offline`, `POST` / `GET TRIAL/estimates`, `GET TRIAL/reload`. Status codes
as the competition's: 404 no such trial, 405 finished (the state line as body) or not running,
409 estimates partly accepted, 400 bad encoding, 422 bad parameter, 423 too fast (a scoring
trial with V > 2). The online timeout rule: the slack s starts at S, each call adds
V*h - (c - p) (h and p: horizon and wall time of the previous call, c: this call's), capped at
S; below 0 the trial ends by timeout.

A GetSensorData log becomes a trial (`trial_from_log`): its lines from the first landmark on,
POSI lines removed, the first landmark as the initial position (`lon,lat,floor`), every body
ASCII (other characters sent as '?'). Every estimate is recorded with its trial time, wall
time, horizon and slack, the one sent with the finishing call (answered 405) too.

No request can wedge it: a call's parameters are checked before the trial changes (a bad
position or horizon is a 422 and the trial stays as it was), a body must have a valid
Content-Length of at most MAX_BODY_BYTES (400, 411, 413 otherwise), a connection that sends
nothing for READ_TIMEOUT_S is closed, and an error in a handler is a 500, never a silent
hang-up.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from ipin_loc_nodes.data.getsensordata import split_lines
from ipin_loc_nodes.evaal.protocol import (
    DEFAULT_HORIZON_S,
    ESTIMATES_HEADER,
    NOT_STARTED_OFFLINE,
    NOT_STARTED_ONLINE,
    Position,
    ProtocolError,
    TrialState,
    line_timestamp,
    next_slack,
    parse_position,
)

BASE_PATH = '/evaalapi/'
CSV = 'text/csv'
TEXT = 'text/plain'
MAX_BODY_BYTES = 16 * 1024 * 1024  # estimates of a whole trial: ~50 bytes each
READ_TIMEOUT_S = 30.0  # a client silent this long (a slow or stalled one) is dropped
MAX_QUERY_FIELDS = 16


@dataclass
class Estimate:
    pts: float  # trial time the estimate is for
    c: float  # wall time of the call that sent it
    h: float  # horizon asked with it
    s: float  # slack left at that call
    pos: str

    def to_line(self) -> str:
        return f'{self.pts:.3f},{self.c:.3f},{self.h:.3f},{self.s:.3f},{self.pos}'


@dataclass
class TrialConfig:
    """name; lines: the data lines, in order; V: slowdown factor (online, >= 1); S: slack (s);
    inipos: the initial position; offline; reloadable: a testing trial (reload, no 423)."""

    name: str
    lines: list[str]
    inipos: str
    V: float = 3.0
    S: float = 15.0
    offline: bool = False
    reloadable: bool = True


class Trial:
    """One trial's state machine; `lock` serialises the calls on it."""

    def __init__(self, config: TrialConfig, clock: Callable[[], float] = time.time) -> None:
        self.config = config
        self.clock = clock
        self.lock = threading.Lock()
        self.stamps = [line_timestamp(line) for line in config.lines]
        self.reset()

    def reset(self) -> None:
        self.state = 'nonstarted'  # running, finished, timeout
        self.trialts = 0.0
        self.inits = 0.0
        self.p = 0.0
        self.h = 0.0
        self.s = float(self.config.S)
        self.next_line = 0
        self.est: list[Estimate] = []
        self.label: str | None = None
        self.last_body = ''
        self.calls = 0

    # --- state ---------------------------------------------------------------------------
    def state_line(self) -> str:
        cfg = self.config
        V = 0.0 if cfg.offline else cfg.V
        if self.state == 'nonstarted':
            rem = NOT_STARTED_OFFLINE if cfg.offline else NOT_STARTED_ONLINE
            return TrialState(0, rem, V, cfg.S, 0, 0, 0, cfg.inipos).to_line()
        last = self.est[-1] if self.est else Estimate(0, 0, 0, 0, cfg.inipos)
        if self.state == 'running':
            trialts, rem = self.trialts, self.remaining()
        else:
            trialts, rem = -1.0, (0.0 if self.state == 'finished' else self.s)
        h = -2.0 if cfg.offline else self.h
        return TrialState(trialts, rem, V, cfg.S, self.p, h, last.pts, last.pos).to_line()

    def remaining(self) -> float:
        V = 0.0 if self.config.offline else self.config.V
        return round(self.p + V * self.h + self.s - self.clock(), 3)

    # --- nextdata ------------------------------------------------------------------------
    def nextdata(self, args: dict[str, str]) -> tuple[int, str]:
        cfg = self.config
        if cfg.offline:
            return self._nextdata_offline(args)
        if 'offline' in args:
            return 422, 'Trial is online, but offline parameter present'
        if self.state in ('finished', 'timeout'):
            return 405, self.state_line()
        h = DEFAULT_HORIZON_S  # the parameters first: a bad one leaves the trial as it was
        if 'horizon' in args:
            try:
                h = float(args['horizon'])
            except ValueError:
                return 422, f'Horizon value not a number: "{args["horizon"][:40]}"'
            if not (h >= 0 and math.isfinite(h)):
                return 422, f'Horizon negative or not finite: "{args["horizon"][:40]}"'
        position = args.get('position')
        if position is not None:
            try:
                parse_position(position)
            except ProtocolError as exc:
                return 422, f'Bad position -- request ignored: {exc}'
        c = self.clock()
        if self.state == 'nonstarted':
            if not self.stamps:
                return 500, f'no data in trial {cfg.name}'
            self.state, self.trialts = 'running', self.stamps[0]
            self.inits, self.p, self.h, self.s = self.stamps[0], 0.0, 0.0, float(cfg.S)
            self.est = [Estimate(self.inits, 0.0, 0.0, cfg.S, cfg.inipos)]
        s, state = self.s, 'running'
        if self.p > 0:
            if not cfg.reloadable and cfg.V > 2 and c - self.p < self.h:
                return 423, 'Too fast, please slow down -- request ignored'
            s = next_slack(s, cfg.V, cfg.S, self.h, c - self.p)
            if s < 0:
                state = 'timeout'
        if state == 'running' and self.next_line >= len(cfg.lines):
            state = 'finished'
        if state != 'timeout':
            label = args.get('label')
            if label is not None and label == self.label:
                return 200, self.last_body  # a retry: the same data, nothing advances
            if position is not None and self.trialts > self.inits:  # the initial time has
                self.est.append(Estimate(self.trialts, c, h, s, position))  # the initial one
        if state != 'running':
            self.s, self.state = s, state
            return 405, self.state_line()
        lines = []
        end = self.trialts + h
        while self.next_line < len(cfg.lines) and (
                self.stamps[self.next_line] is None or self.stamps[self.next_line] < end):
            lines.append(cfg.lines[self.next_line])
            self.next_line += 1
        self.trialts = round(end, 6)
        self.p, self.h, self.s = c, h, s
        self.label = label
        self.last_body = ''.join(line + '\n' for line in lines)
        self.calls += 1
        return 200, self.last_body

    def _nextdata_offline(self, args: dict[str, str]) -> tuple[int, str]:
        if 'offline' not in args:
            return 422, 'Trial is offline, but offline parameter is missing'
        if 'position' in args or 'horizon' in args:
            return 422, "Trial is offline, but 'position' or 'horizon' present"
        if self.state == 'running':  # the second call ends the trial
            self.s = self.remaining()
            self.state = 'timeout' if self.s < 0 else 'finished'
        if self.state in ('finished', 'timeout'):
            return 405, self.state_line()
        self.state, self.p, self.h, self.s = 'running', self.clock(), 0.0, float(self.config.S)
        self.trialts = self.inits = self.stamps[0] if self.stamps else 0.0
        self.est = []
        self.next_line = len(self.config.lines)
        self.calls += 1
        return 200, ''.join(line + '\n' for line in self.config.lines)

    # --- estimates -----------------------------------------------------------------------
    def post_estimates(self, body: bytes, content_type: str) -> tuple[int, str]:
        if self.state != 'running' or not self.config.offline:
            return 405, 'Trial not running (or online): estimates not accepted'
        if self.remaining() < 0:
            self.s, self.state = self.remaining(), 'timeout'
            return 405, 'Trial timed out: estimates not accepted'
        if not content_type.lower().startswith(CSV):
            return 400, f'Content-Type must be {CSV}; charset=us-ascii, got {content_type!r}'
        try:
            text = body.decode('ascii')
        except UnicodeDecodeError:
            return 400, 'Estimates must be US-ASCII'
        bad, accepted, c = [], 0, self.clock()
        for n, line in enumerate(split_lines(text), start=1):
            if not line.strip():
                continue
            pts, _, pos = line.partition(',')
            try:
                t = float(pts)
                parse_position(pos)
                if not math.isfinite(t):
                    raise ValueError(pts)
            except (ValueError, ProtocolError) as exc:
                bad.append(f'line {n}: {exc}')
                continue
            self.est.append(Estimate(t, c, 0.0, self.remaining(), pos.strip()))
            accepted += 1
        if bad:
            return 409, f'{accepted} accepted, {len(bad)} refused: ' + '; '.join(bad[:5])
        return 201, f'{accepted} estimates accepted'

    def estimates_text(self) -> tuple[int, str]:
        if self.state == 'nonstarted':
            return 405, 'Trial not started: no estimates'
        return 200, '\n'.join([ESTIMATES_HEADER, *(e.to_line() for e in self.est)]) + '\n'


def trial_from_log(path: str | Path, name: str | None = None, **config) -> TrialConfig:
    """A GetSensorData log as a trial: the lines from the first POSI on, POSI lines removed,
    the first POSI (`lon,lat,floor`) as the initial position. ValueError: no POSI line."""
    path = Path(path)
    text = path.read_bytes().decode('utf-8', errors='replace')
    text = text.encode('ascii', errors='replace').decode('ascii')
    lines = [line.strip() for line in split_lines(text)]
    first = next((p for ln in lines if ln.startswith('POSI;') and (p := _landmark(ln))), None)
    if first is None:
        raise ValueError(f'{path}: no valid POSI line: no initial position to give')
    t0, position = first
    data = [ln for ln in lines if ln and not ln.startswith(('%', 'POSI;'))
            and (line_timestamp(ln) or -math.inf) >= t0]
    return TrialConfig(name=name or path.stem, lines=data, inipos=position.to_text(), **config)


def _landmark(line: str) -> tuple[float, Position] | None:
    """(t, position) of a POSI line (Ts, counter, lat, lon, floor, ...); None: malformed."""
    f = line.split(';')
    try:
        t = float(f[1])
        position = parse_position(f'{f[4]},{f[3]},{f[5]}')
    except (IndexError, ValueError):  # ProtocolError is a ValueError
        return None
    return (t, position) if math.isfinite(t) else None


class _Handler(BaseHTTPRequestHandler):
    server: EvaalServer
    protocol_version = 'HTTP/1.1'
    timeout = READ_TIMEOUT_S  # StreamRequestHandler: the connection's socket timeout

    def log_message(self, *args) -> None:  # quiet: the tests and the CLI print their own
        pass

    def setup(self) -> None:
        super().setup()
        self.server.connections.add(self.connection)

    def finish(self) -> None:
        self.server.connections.discard(self.connection)
        super().finish()

    def _reply(self, code: int, body: str, content_type: str = CSV) -> None:
        data = body.encode('ascii', errors='replace')
        self.send_response(code)
        self.send_header('Content-Type', content_type)
        self.send_header('Content-Length', str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def _route(self) -> tuple[Trial | None, str, dict[str, str]]:
        url = urlsplit(self.path)
        args = {k: v[-1] for k, v in parse_qs(url.query, keep_blank_values=True,
                                               max_num_fields=MAX_QUERY_FIELDS).items()}
        rest = url.path[len(BASE_PATH):] if url.path.startswith(BASE_PATH) else None
        if rest is None or rest.count('/') != 1:
            return None, '', args
        name, action = rest.split('/')
        return self.server.trials.get(name), action, args

    def do_GET(self) -> None:
        self._guarded(self._get)

    def do_POST(self) -> None:
        self._guarded(self._post)

    def _guarded(self, handle) -> None:
        """Every request gets an answer: a bad query is a 400, a handler's error a 500 (the
        trial checks its parameters before it changes), a stalled or broken connection is
        dropped."""
        try:
            handle()
        except (TimeoutError, ConnectionError):
            self.close_connection = True
        except ValueError as exc:  # parse_qs: too many fields
            self.close_connection = True
            self._reply(400, f'Bad request: {str(exc)[:80]}', TEXT)
        except Exception as exc:
            self.close_connection = True
            self._reply(500, f'Internal error: {type(exc).__name__}', TEXT)

    def _get(self) -> None:
        trial, action, args = self._route()
        if trial is None:
            return self._reply(404, 'No such trial', TEXT)
        with trial.lock:
            self.server.requests += 1
            number = self.server.requests
            if action == 'state':
                code, body = 200, trial.state_line()
            elif action == 'nextdata':
                code, body = trial.nextdata(args)
            elif action == 'estimates':
                code, body = trial.estimates_text()
            elif action == 'reload':
                if not trial.config.reloadable:
                    code, body = 422, 'Trial not reloadable'
                else:
                    trial.reset()
                    code, body = 200, trial.state_line()
            else:
                code, body = 404, f'No such request {action!r}'
        if number in self.server.drop_replies:  # served, but the reply is lost
            self.close_connection = True
            return
        self._reply(code, body, CSV if code in (200, 405) else TEXT)

    def _post(self) -> None:
        length = self._content_length()
        if length is None:
            return
        body = self.rfile.read(length)
        if len(body) < length:  # the client hung up before its body was all in
            self.close_connection = True
            return
        trial, action, _ = self._route()
        if trial is None or action != 'estimates':
            return self._reply(404, 'No such trial or request', TEXT)
        with trial.lock:
            self.server.requests += 1
            number = self.server.requests
            code, text = trial.post_estimates(body, self.headers.get('Content-Type', ''))
        if number in self.server.drop_replies:  # recorded, but the reply is lost
            self.close_connection = True
            return
        self._reply(code, text, TEXT)

    def _content_length(self) -> int | None:
        """The body's length, checked before a byte is read (None: refused and answered; the
        connection is closed, since what follows cannot be trusted)."""
        text = self.headers.get('Content-Length')
        refusal = None
        if text is None:
            refusal = (411, 'Content-Length required')
        elif not text.strip().isdigit():  # 'abc', '-1', '1.5', ''
            refusal = (400, f'Bad Content-Length {text[:20]!r}')
        elif len(text.strip()) > 15 or int(text) > MAX_BODY_BYTES:
            refusal = (413, f'Body of {text.strip()[:20]} bytes, more than {MAX_BODY_BYTES}')
        if refusal is None:
            return int(text)
        self.close_connection = True
        self._reply(*refusal, TEXT)
        return None


class EvaalServer(ThreadingHTTPServer):
    """The test server; `serve_in_thread()` for tests, `serve_forever()` for the CLI."""

    daemon_threads = True
    allow_reuse_address = True

    def handle_error(self, request, client_address) -> None:
        """A connection that broke (reset, timed out): nothing to print, the next goes on."""

    def __init__(self, trials: Iterable[TrialConfig], host: str = '127.0.0.1',
                 port: int = 0, clock: Callable[[], float] = time.time) -> None:
        super().__init__((host, port), _Handler)
        self.trials = {t.name: Trial(t, clock) for t in trials}
        self.requests = 0  # requests on a trial (GET and POST), counted from 1
        self.drop_replies: set[int] = set()  # tests: those requests' replies are never sent
        self.connections: set[socket.socket] = set()  # open (keep-alive) client connections
        self._thread: threading.Thread | None = None

    @property
    def base_url(self) -> str:
        host, port = self.server_address[:2]
        return f'http://{host}:{port}{BASE_PATH}'

    def serve_in_thread(self) -> EvaalServer:
        self._thread = threading.Thread(target=self.serve_forever, kwargs={'poll_interval': 0.05},
                                        daemon=True, name='evaal-server')
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving and drop every open connection, as a killed process would."""
        self.shutdown()
        self.server_close()
        for conn in list(self.connections):
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


def trials_from_folder(logs: Iterable[Path], V: float, S: float, reloadable: bool = True,
                       offline_S: float = 3600.0) -> list[TrialConfig]:
    """Two trials per log: NAME online (V, S) and NAME_offline (slack offline_S)."""
    out = []
    for log in logs:
        online = trial_from_log(log, V=V, S=S, reloadable=reloadable)
        out.append(online)
        out.append(TrialConfig(name=f'{online.name}_offline', lines=online.lines,
                               inipos=online.inipos, V=0.0, S=offline_S, offline=True,
                               reloadable=reloadable))
    return out
