"""Hypothesis strategies of hostile and broken input, and the two budgets of every property.

What broke ipin-loc before (issue 19) and what plain `st.integers()` / `st.text()` never make:
integers of hundreds or thousands of digits (`math.isfinite(int)` overflows, `json.loads`
refuses more than 4300 digits), nesting deeper than the recursion limit, non-finite numbers
spelled every way, the separators `str.splitlines` splits on, and files cut short or with
flipped bits. `both(prop, *strategies)` makes a property two tests: a fixed small budget in
the default run and a long one behind the `fuzz` marker (pytest -m fuzz).
"""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

SHORT_EXAMPLES = 30  # every default run: a few seconds per property
LONG_EXAMPLES = 3000  # pytest -m fuzz

# Characters str.splitlines() breaks a line at, beyond \n and \r.
UNICODE_SEPARATORS = ('\x0b', '\x0c', '\x1c', '\x1d', '\x1e', '\x85', '\u2028', '\u2029')

huge_ints = st.one_of(
    st.integers(),
    st.integers(2**63 - 2, 2**64 + 2),
    st.integers(10**300, 10**320),
    st.integers(1, 9).map(lambda d: -(10**400) * d),
)
# Numbers as JSON or log text: the ones a parser must refuse or take, never crash on.
number_texts = st.one_of(
    huge_ints.map(str),
    st.floats().map(repr),
    st.sampled_from(['nan', 'NaN', 'inf', '-inf', 'Infinity', '-Infinity', '1e400', '-1e400',
                     '1e12', '1e308', '-0', '0x10', '1_000', '', ' ', '1e', '.', '-']),
    st.integers(4000, 5000).map(lambda n: '9' * n),  # past the 4300-digit limit
)


def deep(open_: str = '[', close: str = ']') -> st.SearchStrategy[str]:
    """Nesting around a value, up to far past the recursion limit, closed or not."""
    return st.tuples(st.integers(1, 120_000), st.booleans()).map(
        lambda nb: open_ * nb[0] + ('1' + close * nb[0] if nb[1] else ''))


json_leaves = st.one_of(st.sampled_from(['null', 'true', 'false']), number_texts.filter(
    lambda t: t.strip() not in ('', '.', '-', '1e')), st.text(max_size=6).map(json.dumps))


def _compose(children) -> st.SearchStrategy[str]:
    return st.one_of(
        st.lists(children, max_size=4).map(lambda xs: '[' + ','.join(xs) + ']'),
        st.lists(st.tuples(st.text(max_size=6).map(json.dumps), children), max_size=4).map(
            lambda kv: '{' + ','.join(f'{k}:{v}' for k, v in kv) + '}'))


json_texts = st.recursive(json_leaves, _compose, max_leaves=12)


def json_objects(fields: dict[str, st.SearchStrategy[str]]) -> st.SearchStrategy[str]:
    """JSON objects with these fields (raw JSON value text each), some left out or hostile."""
    value = st.one_of(json_texts, deep().map(lambda d: d))
    pairs = [st.one_of(st.just(None), strat, value).map(
        lambda v, k=k: None if v is None else f'{json.dumps(k)}:{v}')
        for k, strat in fields.items()]
    return st.tuples(*pairs).map(lambda kvs: '{' + ','.join(x for x in kvs if x) + '}')


separators = st.sampled_from(UNICODE_SEPARATORS)


def damaged(data: bytes) -> st.SearchStrategy[bytes]:
    """`data` cut short, with bits flipped, a run zeroed, or bytes spliced in."""
    n = len(data)
    truncated = st.integers(0, max(n - 1, 0)).map(lambda i: data[:i])
    flipped = st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, 7)), min_size=1,
                       max_size=8).map(lambda flips: _flip(data, flips))
    zeroed = st.tuples(st.integers(0, n - 1), st.integers(1, 4096)).map(
        lambda ab: data[:ab[0]] + bytes(min(ab[1], n - ab[0])) + data[ab[0] + ab[1]:])
    spliced = st.tuples(st.integers(0, n), st.binary(min_size=1, max_size=64)).map(
        lambda ib: data[:ib[0]] + ib[1] + data[ib[0]:])
    return st.one_of(truncated, flipped, zeroed, spliced)


def _flip(data: bytes, flips) -> bytes:
    out = bytearray(data)
    for i, bit in flips:
        out[i] ^= 1 << bit
    return bytes(out)


def both(prop, *strategies, long_examples: int = LONG_EXAMPLES, **kwargs):
    """(default test, long test): `prop` under @given(*strategies), SHORT_EXAMPLES in every
    run and `long_examples` behind the `fuzz` marker. No deadline: a loaded machine is slow."""
    common = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                        HealthCheck.data_too_large,
                                                        HealthCheck.filter_too_much,
                                                        HealthCheck.function_scoped_fixture],
                  **kwargs)
    short = settings(max_examples=SHORT_EXAMPLES, derandomize=True, database=None,
                     **common)(given(*strategies)(prop))
    long = pytest.mark.fuzz(settings(max_examples=long_examples, **common)(
        given(*strategies)(prop)))
    return short, long
