# Copyright 2026 modelerr_ros developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""Dropped messages counted from the publishers' sequence numbers, without ROS."""

from modelerr_ros.drops import MAX_STREAMS, SequenceGaps, TopicGaps
import pytest

# (id, sequence numbers as received on one topic, dropped, received)
CASES = [
    ('contiguous', [1, 2, 3, 4], 0, 4),
    ('one_gap', [1, 2, 5, 6], 2, 4),
    ('first_message_late_counts_nothing', [40, 41, 43], 1, 3),   # published before we matched
    ('two_publishers_interleaved', [1, 1, 2, 2, 3, 3], 0, 6),
    ('two_publishers_far_apart', [500, 1, 501, 2, 504, 3, 4, 9], 2 + 4, 8),
    ('publisher_restarted', list(range(1, 11)) + [1, 2, 3, 5], 1, 14),
    ('no_numbers', [None, None, 0], 0, 3),
    ('burst_keeps_the_last', [1, 2, 3] + list(range(51, 101)), 47, 53),
]


@pytest.mark.parametrize('seqs, dropped, received', [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_gaps_on_one_topic(seqs, dropped, received):
    gaps = TopicGaps()
    for s in seqs:
        gaps.seen(s)
    assert (gaps.dropped, gaps.received) == (dropped, received)


def test_sent_equals_received_plus_dropped_for_a_keep_last_queue():
    # a keep-last queue of 5 read at the first message, then once every 12: what the reader
    # gets
    sent, got = 0, []
    queue = []
    for seq in range(1, 121):
        sent += 1
        queue = (queue + [seq])[-5:]
        if seq == 1 or seq % 12 == 0:
            got += queue
            queue = []
    gaps = SequenceGaps(['/imu'])
    for s in got:
        gaps.seen('/imu', {'publication_sequence_number': s})
    assert gaps.received == len(got) == 51
    assert gaps.received + gaps.dropped == sent


def test_per_topic_counts_and_pending_drops():
    gaps = SequenceGaps(['/a', '/b'])
    for s in (1, 4):
        gaps.seen('/a', {'publication_sequence_number': s})
    assert gaps.seen('/b', {'publication_sequence_number': 7}) == 0
    assert gaps.seen('/b', {'publication_sequence_number': 10}) == 2
    assert gaps.dropped == 4 and gaps.received == 4
    assert gaps.take_pending() == {'/a': 2, '/b': 2}
    assert gaps.take_pending() == {}
    assert gaps.numbered()


def test_without_sequence_numbers_drops_are_unknown():
    gaps = SequenceGaps(['/a'])
    assert gaps.numbered()            # nothing received yet: nothing to say
    gaps.seen('/a', {})
    gaps.seen('/a', None)
    assert not gaps.numbered() and gaps.received == 2 and gaps.dropped == 0


def test_streams_are_bounded():
    gaps = TopicGaps()
    for k in range(3 * MAX_STREAMS):
        gaps.seen(3 * MAX_STREAMS - k)   # each number below every stream: a new stream
    assert len(gaps.last) == MAX_STREAMS and gaps.dropped == 0
