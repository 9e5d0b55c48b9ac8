"""EvaalAPI HTTP client (requests): the calls of the protocol, retried on network errors.

A nextdata call carries a `label`, so that after a connection refused / reset, a reply cut
short (ChunkedEncodingError) or a timeout the same call is sent again with the same label and
the server answers it without advancing (back-off 0.2, 0.4, 0.8 ... s, at most `retries`
times). An estimates POST is sent again only once a GET of the estimates shows that the lost
one was not recorded, so it is never recorded twice. 405 is the normal end of a trial
(`Finished`, with its state line); 423 (too fast) is waited out and asked again, at most
MAX_TOO_FAST times; 422, 404, any other answer and every other requests error (too many
redirects, a bad URL, an undecodable body) raise EvaalError with a one-line reason, as does
an answer larger than MAX_ANSWER_BYTES or one that does not follow the formats (an inf in a
state line). A trial whose state goes back to 'not started' in the middle (the server
restarted) raises EvaalError saying so.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass

import requests

from ipin_loc_nodes.data.getsensordata import split_lines
from ipin_loc_nodes.evaal.protocol import (
    DEFAULT_HORIZON_S,
    Position,
    ProtocolError,
    TrialState,
    estimate_line,
    line_timestamp,
    parse_estimates,
    parse_state,
)

CONNECT_TIMEOUT_S = 5.0
READ_TIMEOUT_S = 30.0
RETRIES = 6
BACKOFF_S = 0.2
TOO_FAST_WAIT_S = 0.1
MAX_TOO_FAST = 600  # 423 answers to one call waited out (a minute) before giving up
MAX_ANSWER_BYTES = 1 << 30  # the lines of a whole trial at once: tens of MB
ANSWER_DEADLINE_S = 600.0  # a server that sends its answer a byte at a time
RESTART_TOLERANCE_S = 1.0  # lines out of order in a log are far less late than this
# Retried: the call may not have reached the server, or its answer was lost on the way.
NETWORK_ERRORS = (requests.ConnectionError, requests.Timeout,
                  requests.exceptions.ChunkedEncodingError)


class EvaalError(RuntimeError):
    """The server cannot be used (unreachable, refuses, restarted): a one-line reason."""


@dataclass(frozen=True)
class Finished:
    """A 405 answer: the trial is over; `timed_out` when it ended by the timeout rule."""

    state: TrialState

    @property
    def timed_out(self) -> bool:
        return self.state.rem < 0


@dataclass(frozen=True)
class Answer:
    """A server's answer: its status code and body (ASCII by the protocol, anything else
    replaced)."""

    status_code: int
    text: str


def _one_line(exc: BaseException) -> str:
    return f'{type(exc).__name__}: {" ".join(str(exc).split())[:160]}'


class EvaalClient:
    """One trial on one server: BASE_URL (ending in /evaalapi/) and the trial name."""

    def __init__(self, base_url: str, trial: str, retries: int = RETRIES,
                 backoff_s: float = BACKOFF_S, timeout_s: float = READ_TIMEOUT_S) -> None:
        self.base = base_url if base_url.endswith('/') else base_url + '/'
        self.trial = trial
        self.retries = retries
        self.backoff_s = backoff_s
        self.timeout = (CONNECT_TIMEOUT_S, timeout_s)
        self.session = requests.Session()
        self.session.max_redirects = 5
        self.retried = 0  # requests sent again after a network error
        self.too_fast = 0  # 423 answers waited out
        self._labels = itertools.count(1)
        self.started = False
        self.trial_time: float | None = None  # the trial time of the next online call

    def url(self, what: str) -> str:
        return f'{self.base}{self.trial}/{what}'

    def close(self) -> None:
        self.session.close()

    def _send(self, method: str, what: str, **kwargs) -> Answer:
        """One call and its whole answer (read here, so that a reply cut short is a network
        error of this call). EvaalError for a requests error that no retry mends."""
        url = self.url(what)
        try:
            with self.session.request(method, url, timeout=self.timeout, stream=True,
                                      **kwargs) as response:
                return Answer(response.status_code, self._read(response, url))
        except NETWORK_ERRORS:
            raise
        except requests.RequestException as exc:  # TooManyRedirects, InvalidURL, decoding
            raise EvaalError(f'{url}: {_one_line(exc)}') from None

    @staticmethod
    def _read(response: requests.Response, url: str) -> str:
        chunks, size = [], 0
        deadline = time.monotonic() + ANSWER_DEADLINE_S
        for chunk in response.iter_content(1 << 16):
            size += len(chunk)
            if size > MAX_ANSWER_BYTES:
                raise EvaalError(f'{url}: answer of more than {MAX_ANSWER_BYTES} bytes')
            if time.monotonic() > deadline:
                raise EvaalError(f'{url}: answer still coming after {ANSWER_DEADLINE_S:g} s')
            chunks.append(chunk)
        return b''.join(chunks).decode('ascii', errors='replace')

    def _request(self, method: str, what: str, resend: Callable[[], bool] | None = None,
                 **kwargs) -> Answer | None:
        """One call, sent again (same parameters, so the same label) on a network error;
        `resend()`, asked before each resend, may say the call took effect (False: None is
        returned)."""
        for attempt in itertools.count():
            try:
                return self._send(method, what, **kwargs)
            except NETWORK_ERRORS as exc:
                if attempt >= self.retries:
                    raise EvaalError(f'{self.url(what)}: no answer after {attempt + 1} tries '
                                     f'({type(exc).__name__})') from None
                self.retried += 1
                time.sleep(self.backoff_s * 2**attempt)
                if self.started and what == 'nextdata':
                    self._check_not_restarted()
                if resend is not None:
                    try:
                        if not resend():
                            return None
                    except NETWORK_ERRORS:
                        pass  # still down: the next try tells
        raise AssertionError('unreachable')

    def _check_not_restarted(self) -> None:
        """After a network error mid-trial: a trial 'not started' again means the server
        restarted (its trials with it); resending would start the trial over."""
        try:
            answer = self._send('GET', 'state')
        except NETWORK_ERRORS:
            return  # still down: the caller keeps trying
        if answer.status_code == 200:
            try:
                state = parse_state(answer.text)
            except ProtocolError:
                return
            if state.not_started:
                raise EvaalError(f'{self.url("nextdata")}: the server restarted mid-trial '
                                 '(the trial is "not started" again): the trial is lost')

    def _fail(self, answer: Answer, what: str) -> EvaalError:
        text = ' '.join(answer.text.split())[:160]
        if answer.status_code == 404:
            return EvaalError(f'{self.url(what)}: 404, no such trial {self.trial!r}')
        return EvaalError(f'{self.url(what)}: {answer.status_code} {text}')

    def _state(self, answer: Answer, what: str) -> TrialState:
        try:
            return parse_state(answer.text)
        except ProtocolError as exc:
            raise EvaalError(f'{self.url(what)}: {exc}') from None

    def state(self) -> TrialState:
        answer = self._request('GET', 'state')
        if answer.status_code != 200:
            raise self._fail(answer, 'state')
        return self._state(answer, 'state')

    def nextdata(self, position: Position | None = None,
                 horizon: float = DEFAULT_HORIZON_S) -> str | Finished:
        """Online: record `position` for the current trial time (None: send none), get the
        lines of the next `horizon` seconds. Finished on 405."""
        params = {'horizon': f'{horizon:.6f}'.rstrip('0').rstrip('.'),  # no rounding to %g
                  'label': f'c{next(self._labels)}'}
        if position is not None:
            params['position'] = position.to_text()
        for waits in itertools.count():
            answer = self._request('GET', 'nextdata', params=params)
            if answer.status_code != 423:
                break
            if waits >= MAX_TOO_FAST:
                raise EvaalError(f'{self.url("nextdata")}: still 423 (too fast) after '
                                 f'{MAX_TOO_FAST} waits of {TOO_FAST_WAIT_S:g} s')
            self.too_fast += 1
            time.sleep(TOO_FAST_WAIT_S)
        data = self._data_or_finished(answer, 'nextdata')
        if isinstance(data, str):
            self._check_trial_time(data, horizon)
        return data

    def _check_trial_time(self, body: str, horizon: float) -> None:
        """Each chunk starts where the last one ended; a chunk from far before that is the
        trial started over (a restarted server took our retry as its first call)."""
        first = next((t for line in split_lines(body)
                      if (t := line_timestamp(line)) is not None), None)
        if self.trial_time is None:
            self.trial_time = first
        elif first is not None and first < self.trial_time - RESTART_TOLERANCE_S:
            raise EvaalError(f'{self.url("nextdata")}: the server restarted mid-trial (data '
                             f'from {first:.3f} s again at trial time {self.trial_time:.3f} '
                             's): the trial is lost')
        if self.trial_time is not None:
            self.trial_time += horizon

    def nextdata_offline(self) -> str | Finished:
        """Offline: every line at once (a second call ends the trial: Finished)."""
        answer = self._request('GET', 'nextdata', params={'offline': ''})
        return self._data_or_finished(answer, 'nextdata?offline')

    def _data_or_finished(self, answer: Answer, what: str) -> str | Finished:
        if answer.status_code == 200:
            self.started = True
            return answer.text
        if answer.status_code == 405:
            try:
                state = parse_state(answer.text)
            except ProtocolError as exc:
                raise EvaalError(f'{self.url(what)}: 405 with {exc}') from None
            return Finished(state)
        raise self._fail(answer, what)

    def post_estimates(self, estimates: list[tuple[float, Position]]) -> str:
        """Offline: POST `pts,pos` lines; the server's answer (201) or EvaalError. After a
        network error the POST is sent again only if the server's estimates do not end with
        these (a lost reply: recorded once)."""
        lines = [estimate_line(t, pos) for t, pos in estimates]
        body = ''.join(line + '\n' for line in lines).encode('ascii')
        answer = self._request('POST', 'estimates', resend=lambda: not self._recorded(lines),
                               data=body, headers={'Content-Type': 'text/csv; charset=us-ascii'})
        if answer is None:
            return f'{len(lines)} estimates recorded (the first reply was lost)'
        if answer.status_code != 201:
            raise self._fail(answer, 'estimates')
        return answer.text.strip()

    def _recorded(self, lines: list[str]) -> bool:
        """The server's estimates end with these `pts,pos` lines."""
        if not lines:
            return False
        rows = self.estimates()
        return [f'{pts:.3f},{pos}' for pts, _, _, _, pos in rows[-len(lines):]] == lines

    def estimates(self) -> list[tuple[float, float, float, float, str]]:
        answer = self._request('GET', 'estimates')
        if answer.status_code != 200:
            raise self._fail(answer, 'estimates')
        try:
            return parse_estimates(answer.text)
        except ProtocolError as exc:
            raise EvaalError(f'{self.url("estimates")}: {exc}') from None

    def reload(self) -> TrialState:
        answer = self._request('GET', 'reload')
        if answer.status_code != 200:
            raise self._fail(answer, 'reload')
        self.started, self.trial_time = False, None
        return self._state(answer, 'reload')
