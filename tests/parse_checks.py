"""What the GetSensorData parser must make of any text, however damaged (the unit and the fuzz
tests of the parser share it)."""

from __future__ import annotations

import numpy as np

from ipin_loc_msgs_py.stamps import is_log_time

from ipin_loc_nodes.data.getsensordata import LogfileError, SensorLog, parse_text


def parsed_keeping_only_good_values(text: str) -> SensorLog | None:
    """parse_text(text): a LogfileError names the file (None then); otherwise every data line
    (lines end at '\\n' only; comments and blank lines aside) is counted, kept or skipped, and
    every kept sample is finite, in order and stamped in log time."""
    try:
        log = parse_text(text, 'fuzz.txt')
    except LogfileError as exc:
        assert 'fuzz.txt' in str(exc)
        return None
    data_lines = [ln for ln in text.split('\n') if ln.strip() and not ln.strip().startswith('%')]
    assert sum(log.counts.values()) + sum(log.skipped.values()) == len(data_lines)
    for arr in (log.acce, log.gyro, log.magn, log.ahrs, log.pres, log.posi):
        assert np.all(np.isfinite(arr)) and np.all(np.diff(arr[:, 0]) >= 0)
        assert all(is_log_time(t) for t in arr[:, 0])
    return log
