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

"""
Messages dropped before a node took them, counted from the publishers' sequence numbers.

A DDS writer numbers its samples 1, 2, 3, ...; a subscription callback that takes the message
info gets that number (``publication_sequence_number``). A keep-last queue that overflows
because the node fell behind overwrites the oldest samples, and Fast DDS reports none of them
through the message-lost event: the gap in the numbers is the only trace. Counted here per
topic, ROS-free.

rclpy's message info carries no publisher id, so several publishers on one topic are told apart
by their numbers: a message continues the stream whose last number is just below its own. When
two publishers' numbers are close, a gap in one can be charged to the other; the total per topic
is what counts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

MAX_STREAMS = 16   # publishers tracked per topic (the least recently heard is forgotten)


@dataclass
class TopicGaps:
    """One topic's count: messages received, dropped, and each publisher's last number."""

    received: int = 0
    dropped: int = 0
    numbered: int = 0                      # received with a sequence number
    last: list[int] = field(default_factory=list)   # most recently heard stream last

    def seen(self, seq: int | None) -> int:
        """
        Count one message numbered ``seq`` (None: none); return the messages dropped before it.

        The first message of a stream (a publisher heard for the first time, or restarted: its
        number is not above any stream's) starts a stream and counts no drop, since a
        subscription does not get what was published before it matched.
        """
        self.received += 1
        if not seq or seq < 0:
            return 0
        self.numbered += 1
        below = [k for k, v in enumerate(self.last) if v < seq]
        if not below:
            self.last.append(seq)
            if len(self.last) > MAX_STREAMS:
                del self.last[0]
            return 0
        k = max(below, key=lambda i: self.last[i])   # the stream just below: its own
        gap = seq - self.last[k] - 1
        del self.last[k]
        self.last.append(seq)
        self.dropped += gap
        return gap


class SequenceGaps:
    """
    Per-topic counts of messages received and dropped (gaps in the sequence numbers).

    Parameters
    ----------
    topics : iterable of str
        The topics subscribed to.

    """

    def __init__(self, topics: Any) -> None:
        self.topics: dict[str, TopicGaps] = {t: TopicGaps() for t in topics}
        self.pending: dict[str, int] = dict.fromkeys(self.topics, 0)   # dropped, not logged

    def seen(self, topic: str, info: Mapping[str, Any] | None) -> int:
        """Count one message of ``topic`` with its rclpy message info; return the drops before."""
        seq = None if not info else info.get('publication_sequence_number')
        gap = self.topics[topic].seen(int(seq) if isinstance(seq, int) else None)
        self.pending[topic] += gap
        return gap

    @property
    def dropped(self) -> int:
        """Return the messages dropped on every topic."""
        return sum(g.dropped for g in self.topics.values())

    @property
    def received(self) -> int:
        """Return the messages received on every topic."""
        return sum(g.received for g in self.topics.values())

    def numbered(self) -> bool:
        """Tell whether the middleware numbers the messages (else drops cannot be counted)."""
        return any(g.numbered for g in self.topics.values()) or not self.received

    def take_pending(self) -> dict[str, int]:
        """Return the drops per topic since the last call (the ones not yet logged), and clear."""
        out = {t: n for t, n in self.pending.items() if n}
        self.pending = dict.fromkeys(self.topics, 0)
        return out
