"""Stream marks: the JSON contract, and what a subscriber may conclude from marks and counts."""

from __future__ import annotations

import pytest

from ipin_loc_msgs_py import MessageError
from ipin_loc_msgs_py.stream_marks import END_NS, StreamMark, StreamProgress


def test_mark_round_trips_and_rejects_malformed_json():
    mark = StreamMark({'/wifi': 3, '/imu': 900}, {'/wifi': 12_500_000_000})
    assert StreamMark.from_json(mark.to_json()) == mark
    assert StreamMark.ended({'/imu': 5}).next_ns == {'/imu': None}
    for bad in ('{', '[]', '{"version": 1}', '{"version": 2, "counts": {}}',
                '{"version": 1, "counts": {"/imu": -1}}',
                '{"version": 1, "counts": {"/imu": true}}',
                '{"version": 1, "counts": {}, "next_ns": {"/imu": 1.5}}'):
        with pytest.raises(MessageError):
            StreamMark.from_json(bad)


def test_progress_needs_every_announced_message_before_it_trusts_a_mark():
    progress = StreamProgress(('/wifi', '/pressure'))
    assert progress.complete_before('/wifi') is None and not progress.all_ended()
    # the mark sent after the second scan overtakes that scan
    assert progress.on_mark(StreamMark({'/wifi': 2, '/pressure': 40}, {'/wifi': 9_000}))
    progress.got('/wifi')
    assert progress.complete_before('/wifi') is None  # the second scan is still on its way
    progress.got('/wifi')
    assert progress.complete_before('/wifi') == 9_000
    assert progress.complete_before('/pressure') is None  # no next stamp: only its end tells
    assert not progress.on_mark(StreamMark({'/imu': 5}))  # not our topics
    progress.on_mark(StreamMark.ended({'/wifi': 2, '/pressure': 41}))
    assert progress.ended('/wifi') and not progress.ended('/pressure')
    for _ in range(41):
        progress.got('/pressure')
    assert progress.complete_before('/pressure') == END_NS and progress.all_ended()
    assert progress.sent('/pressure') == 41
