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
Messages to samples: route each topic's messages to its signals and the grid sampler.

Shared by the nodes (live subscriptions) and the bag tools (messages read from a bag), so both
give the same samples from the same messages.
"""

from __future__ import annotations

from operator import attrgetter
from typing import Any, Callable, Sequence

from msg_adapters.fields import has_header, join_stamp, stamp_ns
import numpy as np

from .core.errors import UsageError
from .core.model import LinearModel
from .core.sampler import Sample, sample_all, SampledBatch, Sampler, SamplerSettings


class TopicRouter:
    """
    Signals grouped by topic, feeding one :class:`Sampler`.

    Parameters
    ----------
    model : LinearModel
    specs : sequence of msg_adapters.fields.Signal
        Inputs first, then outputs, in model order.
    settings : SamplerSettings

    """

    def __init__(self, model: LinearModel, specs: Sequence[Any], settings: SamplerSettings
                 ) -> None:
        names = list(model.inputs) + list(model.outputs)
        if [s.name for s in specs] != names:
            raise UsageError(f"signals {[s.name for s in specs]} do not match the model's "
                             f'inputs and outputs {names}')
        self.bound = [s.bind() for s in specs]
        self.sampler = Sampler(settings, model.r, model.m, names)
        self.topics: dict[str, list[tuple[int, Any]]] = {}
        self.types: dict[str, type] = {}
        self.lost: dict[str, int] = {}   # messages the middleware reports lost, per topic
        for idx, b in enumerate(self.bound):
            t = b.spec.topic
            if t in self.types and self.types[t] is not b.cls:
                raise UsageError(f'topic {t!r} is configured with two types: '
                                 f'{self.types[t].__name__} and {b.cls.__name__} (signal '
                                 f'{b.spec.name!r}); one topic has one type')
            self.types[t] = b.cls
            self.topics.setdefault(t, []).append((idx, b))

    def feed(self, topic: str, msg: Any, receive_ns: int | None = None) -> list[Sample]:
        """
        Feed one message of ``topic``: every signal on it, stamped by its header.

        A type without a header is stamped by ``receive_ns``. A zero header stamp (never set),
        a negative one or one whose nanosec is 1e9 or more is rejected as ``no_stamp``, as is
        a header-less message without a receive time.
        """
        sigs = self.topics.get(topic)
        if not sigs:
            return []
        stamp = stamp_ns(msg)
        if stamp is None:
            stamp = receive_ns
        if not stamp or stamp < 0:   # a zero (never set) or negative stamp, or none at all
            self.sampler.reject('no_stamp')
            return []
        out: list[Sample] = []
        for idx, b in sigs:
            v = b.value(msg)
            if v is None:
                self.sampler.reject('field_missing')
                continue
            out.extend(self.sampler.add(idx, stamp, v))
        return out

    def collector(self) -> 'ValueLog':
        """Return a log that takes whole reads (a bag) and samples them at once."""
        return ValueLog(self)


class ValueLog:
    """
    The stamped values of a whole read, in arrival order, sampled at the end.

    ``feeders[topic](msg, receive_ns)`` does what :meth:`TopicRouter.feed` does for one
    message (header stamp, else the receive time; ``no_stamp`` and ``field_missing`` counted)
    but only records the values; :meth:`sample` then gives the samples the router's sampler
    would have given, with its counts.
    """

    def __init__(self, router: TopicRouter) -> None:
        self.router = router
        self.signal: list[int] = []
        self.stamp: list[int] = []
        self.value: list[float] = []
        self.counts = {'no_stamp': 0, 'field_missing': 0}
        self.feeders: dict[str, Callable[[Any, int | None], None]] = {
            t: self._feeder(sigs, router.types[t]) for t, sigs in router.topics.items()}

    def _feeder(self, sigs: list[tuple[int, Any]], cls: type
                ) -> Callable[[Any, int | None], None]:
        signal, stamps, values, counts = self.signal, self.stamp, self.value, self.counts
        funcs = [(idx, b.value_function()) for idx, b in sigs]
        if has_header(cls):    # stamp_ns with the attribute chain resolved once
            get_stamp = attrgetter('header.stamp.sec', 'header.stamp.nanosec')

            def stamp_of(msg: Any) -> int | None:
                return join_stamp(*get_stamp(msg))
        else:
            stamp_of = stamp_ns

        def feed(msg: Any, receive_ns: int | None = None) -> None:
            stamp = stamp_of(msg)
            if stamp is None:
                stamp = receive_ns
            if not stamp or stamp < 0:   # a zero or negative stamp, or none at all
                counts['no_stamp'] += 1
                return
            for idx, value in funcs:
                v = value(msg)
                if v is None:
                    counts['field_missing'] += 1
                    continue
                signal.append(idx)
                stamps.append(stamp)
                values.append(v)
        return feed

    def sample(self) -> SampledBatch:
        """Sample every value logged so far (as the router's sampler fed in order, flushed)."""
        sampler = self.router.sampler
        try:
            stamps = np.array(self.stamp, dtype=np.int64)
        except OverflowError:   # stamps past int64 nanoseconds: the sampler's own integers
            stamps = self.stamp
        batch = sample_all(sampler.settings, sampler.r, sampler.m,
                           np.array(self.signal, dtype=np.int64), stamps,
                           np.array(self.value, dtype=np.float64))
        for k, v in self.counts.items():
            batch.counts[k] = batch.counts.get(k, 0) + v
        return batch
