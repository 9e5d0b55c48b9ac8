"""EvaalAPI HTTP client (requests): the calls of the protocol, retried on network errors.

A nextdata call carries a `label`, so that after a connection refused / reset or a timeout
the same call is sent again with the same label and the server answers it without advancing
(back-off 0.2, 0.4, 0.8 ... s, at most `retries` times). 405 is the normal end of a trial
(`Finished`, with its state line); 423 (too fast) is waited out and asked again; 422, 404
and any other answer raise EvaalError with a one-line reason. A trial whose state goes back to
'not started' in the middle (the server restarted) raises EvaalError saying so.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import requests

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
RESTART_TOLERANCE_S = 1.0  # lines out of order in a log are far less late than this
NETWORK_ERRORS = (requests.ConnectionError, requests.Timeout)


class EvaalError(RuntimeError):
    """The server cannot be used (unreachable, refuses, restarted): a one-line reason."""


@dataclass(frozen=True)
class Finished:
    """A 405 answer: the trial is over; `timed_out` when it ended by the timeout rule."""

    state: TrialState

    @property
    def timed_out(self) -> bool:
        return self.state.rem < 0


def _body(response: requests.Response) -> str:
    """The body as text: ASCII by the protocol, anything else replaced, never an error."""
    return response.content.decode('ascii', errors='replace')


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
        self.retried = 0  # requests sent again after a network error
        self.too_fast = 0  # 423 answers waited out
        self._labels = itertools.count(1)
        self.started = False
        self.trial_time: float | None = None  # the trial time of the next online call

    def url(self, what: str) -> str:
        return f'{self.base}{self.trial}/{what}'

    def close(self) -> None:
        self.session.close()

    def _request(self, method: str, what: str, **kwargs) -> requests.Response:
        """One call, sent again (same parameters, so the same label) on a network error."""
        for attempt in itertools.count():
            try:
                return self.session.request(method, self.url(what), timeout=self.timeout,
                                            **kwargs)
            except NETWORK_ERRORS as exc:
                if attempt >= self.retries:
                    reason = type(exc).__name__
                    raise EvaalError(f'{self.url(what)}: no answer after {attempt + 1} tries '
                                     f'({reason})') from None
                self.retried += 1
                time.sleep(self.backoff_s * 2**attempt)
                if self.started and what == 'nextdata':
                    self._check_not_restarted()
        raise AssertionError('unreachable')

    def _check_not_restarted(self) -> None:
        """After a network error mid-trial: a trial 'not started' again means the server
        restarted (its trials with it); resending would start the trial over."""
        try:
            response = self.session.get(self.url('state'), timeout=self.timeout)
        except NETWORK_ERRORS:
            return  # still down: the caller keeps trying
        if response.status_code == 200:
            try:
                state = parse_state(_body(response))
            except ProtocolError:
                return
            if state.not_started:
                raise EvaalError(f'{self.url("nextdata")}: the server restarted mid-trial '
                                 '(the trial is "not started" again): the trial is lost')

    def _fail(self, response: requests.Response, what: str) -> EvaalError:
        text = ' '.join(_body(response).split())[:160]
        if response.status_code == 404:
            return EvaalError(f'{self.url(what)}: 404, no such trial {self.trial!r}')
        return EvaalError(f'{self.url(what)}: {response.status_code} {text}')

    def state(self) -> TrialState:
        response = self._request('GET', 'state')
        if response.status_code != 200:
            raise self._fail(response, 'state')
        try:
            return parse_state(_body(response))
        except ProtocolError as exc:
            raise EvaalError(f'{self.url("state")}: {exc}') from None

    def nextdata(self, position: Position | None = None,
                 horizon: float = DEFAULT_HORIZON_S) -> str | Finished:
        """Online: record `position` for the current trial time (None: send none), get the
        lines of the next `horizon` seconds. Finished on 405."""
        params = {'horizon': f'{horizon:.6f}'.rstrip('0').rstrip('.'),  # no rounding to %g
                  'label': f'c{next(self._labels)}'}
        if position is not None:
            params['position'] = position.to_text()
        while True:
            response = self._request('GET', 'nextdata', params=params)
            if response.status_code != 423:
                break
            self.too_fast += 1
            time.sleep(TOO_FAST_WAIT_S)
        answer = self._data_or_finished(response, 'nextdata')
        if isinstance(answer, str):
            self._check_trial_time(answer, horizon)
        return answer

    def _check_trial_time(self, body: str, horizon: float) -> None:
        """Each chunk starts where the last one ended; a chunk from far before that is the
        trial started over (a restarted server took our retry as its first call)."""
        first = next((t for line in body.splitlines()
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
        response = self._request('GET', 'nextdata', params={'offline': ''})
        return self._data_or_finished(response, 'nextdata?offline')

    def _data_or_finished(self, response: requests.Response, what: str) -> str | Finished:
        if response.status_code == 200:
            self.started = True
            return _body(response)
        if response.status_code == 405:
            try:
                state = parse_state(_body(response))
            except ProtocolError as exc:
                raise EvaalError(f'{self.url(what)}: 405 with {exc}') from None
            return Finished(state)
        raise self._fail(response, what)

    def post_estimates(self, estimates: list[tuple[float, Position]]) -> str:
        """Offline: POST `pts,pos` lines; the server's answer (201) or EvaalError."""
        body = ''.join(estimate_line(t, pos) + '\n' for t, pos in estimates).encode('ascii')
        response = self._request('POST', 'estimates', data=body,
                                 headers={'Content-Type': 'text/csv; charset=us-ascii'})
        if response.status_code != 201:
            raise self._fail(response, 'estimates')
        return _body(response).strip()

    def estimates(self) -> list[tuple[float, float, float, float, str]]:
        response = self._request('GET', 'estimates')
        if response.status_code != 200:
            raise self._fail(response, 'estimates')
        return parse_estimates(_body(response))

    def reload(self) -> TrialState:
        response = self._request('GET', 'reload')
        if response.status_code != 200:
            raise self._fail(response, 'reload')
        self.started, self.trial_time = False, None
        return parse_state(_body(response))
