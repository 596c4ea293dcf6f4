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
rosbag2 bags (MCAP or sqlite3) with the ``rosbags`` library.

Bags are read into records, written, summarised, replayed onto live topics and recorded from
live topics.

Reading uses the nodes' own path (:class:`modelerr_ros.ingest.TopicRouter` and the grid
sampler), with the bag's log time as the receive time for types without a header, so offline
and live give the same samples. Message bytes are CDR; they are deserialized with
``rclpy.serialization`` into the same classes the nodes receive.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import mmap
import os
from pathlib import Path
import shutil
import struct
import sys
import tempfile
import threading
import time
from typing import Any, Callable, Iterator, Sequence, TYPE_CHECKING
import zlib

import numpy as np

from .core.errors import DataError, UsageError

if TYPE_CHECKING:  # for the annotations only
    from .core.model import LinearModel
    from .core.records import Record
    from .core.sampler import SamplerSettings
    from .ingest import TopicRouter

# The message layer (msg_adapters, the topic router, the player) is imported by the functions
# that use it: the ``modelerr`` command imports this module for :func:`is_bag` on every data
# path, and a CSV estimate should not pay for the bag machinery.
BAG_SUFFIXES = ('.mcap', '.db3')
STORAGES = ('mcap', 'sqlite3')


def is_bag(path: str | Path) -> bool:
    """
    Tell whether ``path`` is a rosbag2 folder or a .mcap / .db3 file.

    A folder is one when it holds a ``metadata.yaml`` or a ``.mcap`` / ``.db3`` file (a folder
    named ``d.csv`` with neither is not a bag; the CSV reader says it is a folder).
    """
    p = Path(path)
    if p.is_dir():
        return (p / 'metadata.yaml').exists() or any(
            q.suffix in BAG_SUFFIXES for q in p.iterdir() if q.is_file())
    return p.suffix in BAG_SUFFIXES


_MCAP_MAGIC = b'\x89MCAP0\r\n'
_OP_CHUNK, _OP_DATA_END, _OP_FOOTER = 0x06, 0x0F, 0x02


class ChecksumError(DataError):
    """An MCAP chunk whose bytes do not match its CRC-32: the bag was changed or damaged."""


def _chunks(view: Any) -> Iterator[tuple[int, int, int, int, str, int, int]]:
    """
    Yield the chunk records of an MCAP file's data section (bytes or mmap) up to its end or a cut.

    Each as (index, offset, start_ns, end_ns, compression, offset of the records, CRC offset);
    the records' (compressed) size is the uint64 before them.
    """
    if bytes(view[:8]) != _MCAP_MAGIC:
        return
    off, k, total = 8, 0, len(view)
    while off + 9 <= total:
        op = view[off]
        (length,) = struct.unpack_from('<Q', view, off + 1)
        body, end = off + 9, off + 9 + length
        if end > total or op == _OP_DATA_END:
            return                   # a file cut short (read up to it), or the summary
        if op == _OP_CHUNK and length >= 40:
            t0, t1 = struct.unpack_from('<QQ', view, body)
            (n_comp,) = struct.unpack_from('<I', view, body + 28)
            comp = bytes(view[body + 32:body + 32 + n_comp]).decode('utf-8', 'replace')
            yield k, off, t0, t1, comp, body + 40 + n_comp, body + 24
            k += 1
        off = end


def _chunk_records(view: Any, comp: str, at: int, crc_at: int) -> bytes | None:
    """Return a chunk's records as written (None: a compression this cannot undo here)."""
    (usize,) = struct.unpack_from('<Q', view, crc_at - 8)
    (size,) = struct.unpack_from('<Q', view, at - 8)
    data = view[at:at + size]
    if not comp:
        return data
    try:
        from rosbags.rosbag2.storage_mcap import DECOMPRESSORS
        return DECOMPRESSORS[comp](bytes(data), usize)
    except Exception:  # noqa: BLE001 - left to the bag reader, which checks the CRC too
        return None


_FOOTER = 1 + 8 + 8 + 8 + 4      # opcode, length, summary start, offsets start, summary CRC


def _summary(view: Any) -> tuple[int, int, int] | None:
    """
    Return (summary start, end of the CRC'd bytes, offset of the summary CRC), or None.

    None: no footer at the end (a file cut short, read as such) or no summary section. The
    summary CRC covers the summary section and the footer up to the CRC itself.
    """
    total = len(view)
    at = total - 8 - _FOOTER
    if at < 8 or bytes(view[total - 8:]) != _MCAP_MAGIC or view[at] != _OP_FOOTER:
        return None
    start, _ = struct.unpack_from('<QQ', view, at + 9)
    if not 8 <= start < at:
        return None
    return start, at + _FOOTER - 4, at + _FOOTER - 4


def check_chunk_crcs(path: str | Path, bag: str | None = None) -> tuple[int, int]:
    """
    Check every MCAP chunk's CRC-32 (a chunk written without one, CRC 0, is not checked).

    Returns (chunks checked, chunks without a CRC) over a ``.mcap`` file or every ``.mcap`` of
    a bag folder (a split recording has several); anything else returns (0, 0).

    Raises
    ------
    ChecksumError
        Naming the bag, the chunk (its index, byte offset and time span).

    """
    p = Path(path)
    files = sorted(p.glob('*.mcap')) if p.is_dir() else [p] if p.suffix == '.mcap' else []
    checked = unchecked = 0
    for mfile in files:
        a, b = _check_file_crcs(mfile, bag or path)
        checked += a
        unchecked += b
    return checked, unchecked


def _check_file_crcs(mfile: Path, bag: str | Path) -> tuple[int, int]:
    checked = unchecked = 0
    with open(mfile, 'rb') as fh:
        try:
            mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        except ValueError:          # an empty file: the reader says what it is
            return 0, 0
        with mm:
            for k, off, t0, t1, comp, at, crc_at in _chunks(mm):
                (crc,) = struct.unpack_from('<I', mm, crc_at)
                raw = _chunk_records(mm, comp, at, crc_at) if crc else None
                if raw is None:
                    unchecked += 1
                    continue
                if zlib.crc32(raw) != crc:
                    raise ChecksumError(
                        f'bag {str(bag)!r}: chunk {k} ({mfile.name} byte {off}, '
                        f'messages {t0 * 1e-9:.3f} to {t1 * 1e-9:.3f} s) does not match its '
                        'CRC-32: the bag was changed or damaged after it was written; use the '
                        'original recording')
                checked += 1
            _check_summary(mm, mfile, bag)
    return checked, unchecked


def _check_summary(mm: Any, mfile: Path, bag: str | Path) -> None:
    """Refuse an MCAP file whose summary section (channels, indexes) fails its CRC-32."""
    where = _summary(mm)
    if where is None:
        return
    start, end, crc_at = where
    (crc,) = struct.unpack_from('<I', mm, crc_at)
    if crc and zlib.crc32(mm[start:end]) != crc:
        raise ChecksumError(f'bag {str(bag)!r}: the summary section of {mfile.name} (its '
                            'channels, schemas and indexes, from byte '
                            f'{start}) does not match its CRC-32: the bag was changed or '
                            'damaged after it was written; use the original recording')


def _write_chunk_crcs(mfile: Path) -> int:
    """Fill in the CRC-32 of every chunk written without one (rosbags writes 0); return them."""
    n = 0
    with open(mfile, 'r+b') as fh:
        with mmap.mmap(fh.fileno(), 0) as mm:
            for _, _, _, _, comp, at, crc_at in _chunks(mm):
                if struct.unpack_from('<I', mm, crc_at)[0]:
                    continue
                raw = _chunk_records(mm, comp, at, crc_at)
                if raw is None:
                    continue
                struct.pack_into('<I', mm, crc_at, zlib.crc32(raw))
                n += 1
            where = _summary(mm)       # the summary's CRC too (rosbags writes 0: none)
            if where is not None and not struct.unpack_from('<I', mm, where[2])[0]:
                struct.pack_into('<I', mm, where[2], zlib.crc32(mm[where[0]:where[1]]))
            mm.flush()
        os.fsync(fh.fileno())
    return n


CRC_KEY = 'modelerr.messages_crc32'   # custom_data: each topic's message count and CRC sum


class _TopicCrcs:
    """
    Each topic's message count and the sum (mod 2**64) of its messages' CRC-32s.

    A message's CRC-32 covers its stamp (8 bytes) and its bytes; the sum does not depend on
    the order the messages are read in. A bag's own storage need not check its data (SQLite
    does not): the bags this package writes carry these in ``custom_data`` of metadata.yaml,
    and a reader that finds them checks every configured topic's messages against them.
    """

    def __init__(self) -> None:
        self.sums: dict[str, tuple[int, int]] = {}

    def add(self, topic: str, stamp: int, raw: Any) -> None:
        c = zlib.crc32(raw, zlib.crc32(struct.pack('<q', int(stamp))))
        n, total = self.sums.get(topic, (0, 0))
        self.sums[topic] = (n + 1, (total + c) % (1 << 64))

    def text(self) -> str:
        return ','.join(f'{t}={n}:{c:016x}' for t, (n, c) in sorted(self.sums.items()))


def _stored_crcs(path: str | Path) -> dict[str, tuple[int, int]] | None:
    """Return the per-topic sums a bag folder's metadata.yaml carries (None: it has none)."""
    import yaml

    meta = Path(path) / 'metadata.yaml'
    if not meta.is_file():
        return None
    try:
        info = yaml.safe_load(meta.read_text()).get('rosbag2_bagfile_information', {})
        text = (info.get('custom_data') or {}).get(CRC_KEY)
        if text is None:
            return None
        out = {}
        for item in str(text).split(','):
            topic, value = item.rsplit('=', 1)
            n, c = value.split(':')
            out[topic] = (int(n), int(c, 16))
        return out
    except (AttributeError, ValueError, yaml.YAMLError) as exc:
        raise ChecksumError(f'bag {str(path)!r}: its message checksums in metadata.yaml are '
                            f'unreadable ({type(exc).__name__}); the bag was changed or damaged: '
                            'record or simulate it again') from None


def _reader(path: str | Path):
    from rosbags.rosbag2 import Reader

    p = Path(path)
    if not p.exists():
        raise UsageError(f'bag {str(p)!r} not found')
    if p.is_dir() and not (p / 'metadata.yaml').exists():
        raise DataError(f'bag {str(p)!r}: no metadata.yaml in the folder; pass the .mcap or '
                        '.db3 file itself')
    check_chunk_crcs(p)         # a changed byte is refused before any message is used
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds
        raise DataError(f'bag {str(p)!r} cannot be opened ({type(exc).__name__}: {exc}); is it '
                        'a complete rosbag2 recording?') from None
    return reader


def _mcap_file(path: Path) -> Path | None:
    if path.is_file() and path.suffix == '.mcap':
        return path
    if path.is_dir():
        files = sorted(path.glob('*.mcap'))
        return files[0] if len(files) == 1 else None
    return None


class _StreamConn:
    """A damaged MCAP file's channel, shaped like a rosbags connection."""

    def __init__(self, topic: str, msgtype: str) -> None:
        self.topic, self.msgtype, self.msgcount = topic, msgtype, 0


class _McapStream:
    """
    Sequential reader for an MCAP file without a valid end (a recorder that died).

    It yields what is there, chunk by chunk, and stops at the damage.
    """

    def __init__(self, path: Path) -> None:
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader

        self.path = path
        self.error: str | None = None
        self.items: list[tuple[_StreamConn, int, bytes]] = []
        schemas: dict[int, str] = {}
        chans: dict[int, _StreamConn] = {}
        try:
            with open(path, 'rb') as fh:
                for rec in StreamReader(fh).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, Channel):
                        chans[rec.id] = _StreamConn(rec.topic, schemas.get(rec.schema_id, ''))
                    elif isinstance(rec, Message) and rec.channel_id in chans:
                        c = chans[rec.channel_id]
                        c.msgcount += 1
                        self.items.append((c, rec.log_time, rec.data))
        except Exception as exc:  # noqa: BLE001 - the damage itself
            self.error = f'{type(exc).__name__}: {exc}' if str(exc) else type(exc).__name__
        self.items.sort(key=lambda it: it[1])
        self.connections = list(chans.values())

    def messages(self, connections=None):
        wanted = None if connections is None else {id(c) for c in connections}
        for c, t, data in self.items:
            if wanted is None or id(c) in wanted:
                yield c, t, data

    def close(self) -> None:
        pass


@dataclass
class BagReport:
    """What reading a bag did."""

    path: str
    messages: int = 0
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    records: int = 0
    samples: int = 0


def _check_topics(reader, specs: Sequence[Any], path: str) -> dict[str, Any]:
    by_topic: dict[str, Any] = {}
    for c in reader.connections:
        by_topic.setdefault(c.topic, c)
    found = ', '.join(f'{t} ({c.msgtype})' for t, c in sorted(by_topic.items())) or 'none'
    for s in specs:
        c = by_topic.get(s.topic)
        if c is None:
            raise DataError(f'bag {path!r} has no topic {s.topic!r} for signal {s.name!r}; its '
                            f'topics: {found}')
        if c.msgtype != s.type:
            raise DataError(f'bag {path!r}: topic {s.topic!r} is {c.msgtype}, the signal '
                            f'{s.name!r} expects {s.type}; fix signals.{s.name}.type')
    return by_topic


def read_bag(model: LinearModel, path: str | Path, specs: Sequence[Any],
             settings: SamplerSettings, skip_bad_stamps: bool = False, *,
             progress: Callable[[int, int], None] | None = None
             ) -> tuple[list[Record], BagReport]:
    """
    Read the records (one per continuous stretch) from a bag, sampled as the nodes sample.

    ``progress(done, total)`` (optional) is called with the messages read on the configured
    topics every 4096 messages and at the end.

    Raises
    ------
    DataError
        Missing topic, wrong type, unreadable or empty bag, stamps going backwards (unless
        ``skip_bad_stamps``), no complete sample.

    """
    from .ingest import TopicRouter

    p = str(path)
    router = TopicRouter(model, specs, settings)
    report = BagReport(path=p)
    reader = _open_reader(path, report)
    try:
        batch = _feed(reader, router, specs, report, progress)
    finally:
        reader.close()
    counts = batch.counts
    report.counts.update({k: v for k, v in counts.items() if v})
    if report.messages == 0:
        raise DataError(f'bag {p!r} has no messages on the configured topics '
                        f'({", ".join(router.topics)})')
    back = counts.get('out_of_order', 0) + counts.get('time_reset', 0)
    if back and not skip_bad_stamps:
        raise DataError(f'bag {p!r}: stamps go backwards ({counts.get("out_of_order", 0)} '
                        f'message(s) older than their predecessor, {counts.get("time_reset", 0)} '
                        'jump(s) back); fix the recording or pass --skip-bad-stamps to drop '
                        'them')
    records = _records(batch, p, report)
    skipped = {k: v for k, v in counts.items() if v and k not in ('record_reset',)}
    if skipped:
        report.warnings.append('skipped: ' + ', '.join(f'{v} {k.replace("_", " ")}'
                                                       for k, v in skipped.items()))
    if not records:
        raise DataError(f'bag {p!r} gives no complete record: every input needs messages and '
                        'two consecutive grid instants')
    report.records = len(records)
    report.samples = sum(r.N for r in records)
    return records, report


def _open_reader(path: str | Path, report: BagReport):
    """Open a bag; a damaged MCAP file is read sequentially up to the damage (warned)."""
    try:
        return _reader(path)
    except ChecksumError:
        raise
    except DataError as exc:
        mfile = _mcap_file(Path(path))
        if mfile is None:
            raise
        try:
            reader = _McapStream(mfile)
        except ImportError:
            raise exc from None
        if not reader.items:
            raise DataError(f'{exc}; no complete chunk of messages could be read either') \
                from None
        report.warnings.append(f'bag {report.path!r} has no valid end (truncated or corrupt: '
                               f'{reader.error}); read the {len(reader.items)} messages before '
                               'the damage sequentially, everything after is skipped')
        return reader


def _feed(reader, router: TopicRouter, specs: Sequence[Any], report: BagReport,
          progress: Callable[[int, int], None] | None):
    """
    Decode the configured topics' messages in log order and sample them; count the bad.

    The values are collected per message (:class:`modelerr_ros.ingest.ValueLog`) and sampled
    once at the end, which gives the samples and counts feeding the router message by message
    gives. Returns the :class:`modelerr_ros.core.sampler.SampledBatch`.
    """
    from rclpy.serialization import deserialize_message

    p = report.path
    by_topic = _check_topics(reader, specs, p)
    conns = [by_topic[t] for t in router.topics]
    for c in reader.connections:
        report.topics[c.topic] = (c.msgtype, c.msgcount)
    total = sum(int(getattr(c, 'msgcount', 0) or 0) for c in conns)
    log = router.collector()
    route = {t: (router.types[t], f) for t, f in log.feeders.items()}
    seen = decoded = undecodable = 0
    failure = None
    stored = None if isinstance(reader, _McapStream) else _stored_crcs(p)
    crcs = _TopicCrcs()
    try:
        for conn, stamp, raw in reader.messages(connections=conns):
            seen += 1
            if stored is not None:
                crcs.add(conn.topic, stamp, raw)
            if progress is not None and not seen & 4095:
                progress(seen, total)
            cls, feed = route[conn.topic]
            try:
                msg = deserialize_message(bytes(raw), cls)
            except Exception as exc:  # noqa: BLE001
                undecodable += 1
                if undecodable == 1:
                    report.warnings.append(f'message on {conn.topic} at log time '
                                           f'{stamp * 1e-9:.6f} s cannot be decoded ({exc})')
                continue
            decoded += 1
            feed(msg, int(stamp))
    except Exception as exc:  # noqa: BLE001 - truncated or corrupt storage
        failure = exc
    report.messages = decoded
    if stored is not None and failure is None:
        _check_topic_crcs(p, stored, crcs, router.topics)
    if undecodable:
        report.counts['undecodable'] = undecodable
    check_spacing(log.signal, log.stamp, log.value, router.sampler, p)
    batch = log.sample()
    if failure is not None:
        if not batch.live:
            raise DataError(f'bag {p!r} is unreadable after {report.messages} messages '
                            f'({type(failure).__name__}: {failure})') from None
        report.warnings.append(
            f'bag {p!r} is truncated or corrupt after {report.messages} messages '
            f'({type(failure).__name__}: {failure}); using the {batch.live} samples read '
            'before that')
    if progress is not None:
        progress(seen, total)
    return batch


def _check_topic_crcs(p: str, stored: dict[str, tuple[int, int]], crcs: _TopicCrcs,
                      topics: Sequence[str]) -> None:
    """Refuse a bag whose messages on a configured topic differ from what was written."""
    for t in topics:
        if t not in stored and t in crcs.sums:
            raise ChecksumError(f'bag {p!r}: its checksums name no {t}, whose messages it has '
                                '(metadata.yaml was edited): record or simulate it again, or '
                                'repair it from a copy')
        if t in stored and crcs.sums.get(t, (0, 0)) != stored[t]:
            raise ChecksumError(f'bag {p!r}: the messages on {t} do not match the checksum '
                                'written with the bag (changed or damaged since it was '
                                'written): record or simulate it again, or repair it from a '
                                'copy')


OFF_GRID_SHARE = 0.05   # share of an input's value changes off the dt grid that is refused
SLOWER_FACTOR = 1.5     # every signal's spacing this many dt or more: a dt that does not fit


def check_spacing(signal: Sequence[int], stamp: Sequence[int], value: Sequence[float],
                  sampler: Any, path: str) -> None:
    """
    Refuse a bag whose message spacing does not fit the model's ``dt`` by a factor.

    Two cases change the result silently otherwise. Every signal slower than the grid (all
    median spacings ``SLOWER_FACTOR`` dt or more): each message would make several samples.
    An input whose value changes off the grid (more than ``OFF_GRID_SHARE`` of its changes
    less than 0.75 dt after the previous change, or not about a whole number of dt after
    it): holding the value at each grid instant drops the changes between them, and the
    model is fed an input the aircraft never had. Outputs faster than the grid are sampled
    at the grid instants (right), and so is an input published faster than the grid whose
    value only changes on it (a held command republished).
    """
    sig = np.asarray(signal, dtype=np.int64)
    if sig.size == 0:
        return
    st = np.asarray(stamp, dtype=np.int64)
    val = np.asarray(value, dtype=float)
    dt_ns = float(sampler.dt_ns)
    dt = dt_ns * 1e-9
    names = list(sampler.names)
    spacings = []
    for i, name in enumerate(names):
        sel = sig == i
        if np.count_nonzero(sel) < 3:
            continue
        s_i, v_i = st[sel], val[sel]   # in log order: a clock restart is a gap below 0
        d = np.diff(s_i)
        d = d[d > 0]
        if d.size:
            spacings.append(float(np.median(d)))
        if i >= sampler.r:
            continue
        changed = np.flatnonzero(v_i[1:] != v_i[:-1]) + 1
        gaps = np.diff(s_i[changed]) / dt_ns
        # only changes within one stretch (no clock restart, no gap that ends a record)
        gaps = gaps[(gaps > 0) & (gaps * dt_ns <= sampler.gap_ns)]
        if gaps.size < 3:
            continue
        off = (gaps < 0.75) | (np.abs(gaps - np.round(gaps)) > 0.25)
        if np.count_nonzero(off) > OFF_GRID_SHARE * gaps.size:
            step = float(np.median(d)) * 1e-9 if d.size else float('nan')
            raise DataError(
                f'bag {path!r}: input {name!r} comes every {step:.6g} s and changes between '
                f"the model's {dt:.6g} s samples ({int(np.count_nonzero(off))} of "
                f'{gaps.size} changes off the dt grid); holding it at dt would drop those '
                f"changes: set the model dt to the data's {step:.6g} s, or low-pass and "
                f'resample the input to {dt:.6g} s before')
    if len(spacings) == len(names) and min(spacings) >= SLOWER_FACTOR * dt_ns:
        step = min(spacings) * 1e-9
        raise DataError(f'bag {path!r}: every signal comes every {step:.6g} s or slower, '
                        f'{step / dt:.3g} times the model dt {dt:.6g} s: each message would '
                        f"make several samples; set the model dt to the data's {step:.6g} s "
                        '(or record the signals at dt)')


def _records(batch, p: str, report: BagReport) -> list[Record]:
    """Split the samples by record; a record of fewer than two samples is skipped (warned)."""
    from .core.records import Record

    records: list[Record] = []
    rids, starts, sizes = np.unique(batch.record, return_index=True, return_counts=True)
    name = Path(p).name
    for rid, i, n in zip(rids.tolist(), starts.tolist(), sizes.tolist()):
        if n < 2:
            report.warnings.append(f'record {rid} of {name} has only {n} sample: skipped')
            continue
        records.append(Record(time=batch.time[i:i + n].copy(), u=batch.u[i:i + n].copy(),
                              y=batch.y[i:i + n].copy(),
                              name=f'{name}#{rid}' if len(rids) > 1 else name))
    return records


def write_bag(path: str | Path, messages: Iterator[tuple[int, str, Any]],
              storage: str = 'mcap') -> int:
    """Write ``(stamp_ns, topic, message)`` (rclpy messages) to a new rosbag2 bag."""
    from msg_adapters.fields import type_name
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import StoragePlugin
    from rosbags.typesys import Stores, get_typestore

    if storage not in STORAGES:
        raise UsageError(f'storage {storage!r} is unknown: use one of {STORAGES}')
    p = Path(path)
    if p.exists():
        raise UsageError(f'{str(p)!r} exists: rosbag2 writes a new folder; remove it or choose '
                         'another name')
    typestore = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    n = 0
    # written in a hidden folder beside the target and renamed when complete: a failure never
    # leaves a partial bag under the requested name
    p.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f'.{p.name}.', suffix='.tmp', dir=str(p.parent)))
    try:
        with Writer(stage / p.name, version=9, storage_plugin=plugin) as writer:
            conns: dict[str, Any] = {}
            crcs = _TopicCrcs()
            for stamp, topic, msg in messages:
                conn = conns.get(topic)
                if conn is None:
                    conn = writer.add_connection(topic, type_name(type(msg)),
                                                 typestore=typestore)
                    conns[topic] = conn
                raw = serialize_message(msg)
                writer.write(conn, int(stamp), raw)
                crcs.add(topic, int(stamp), raw)
                n += 1
            writer.set_custom_data(CRC_KEY, crcs.text())
        for mfile in (stage / p.name).glob('*.mcap'):
            _write_chunk_crcs(mfile)    # rosbags leaves them 0 (none); readers check them
        os.rename(stage / p.name, p)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return n


def bag_info(path: str | Path, model: LinearModel | None = None,
             specs: Sequence[Any] | None = None) -> str:
    """Report the topics, types, counts, duration, and which configured signals the bag has."""
    reader = _reader(path)
    try:
        lines = [f'bag: {path}', f'storage: {Path(path).suffix or "folder"}, '
                 f'{reader.message_count} messages']
        if reader.message_count:
            start, end = reader.start_time * 1e-9, reader.end_time * 1e-9
            lines.append(f'start {start:.3f} s, end {end:.3f} s, duration {end - start:.3f} s')
        lines.append('topics:')
        by_topic: dict[str, Any] = {}
        for c in reader.connections:
            by_topic.setdefault(c.topic, c)
            lines.append(f'  {c.topic:30s} {c.msgtype:40s} {c.msgcount:8d}')
        if specs is not None:
            lines.append('signals:')
            for s in specs:
                c = by_topic.get(s.topic)
                if c is None:
                    state = 'MISSING topic'
                elif c.msgtype != s.type:
                    state = f'WRONG type {c.msgtype}'
                else:
                    state = f'ok ({c.msgcount} messages)'
                lines.append(f'  {s.name:10s} {s.topic} {s.field} -> {state}')
        return '\n'.join(lines)
    finally:
        reader.close()


def replay(path: str | Path, rate: float = 1.0, start: float = 0.0,
           topics: Sequence[str] | None = None, clock: bool = False, wait_subscribers: int = 0,
           wait_timeout: float = 20.0, progress: bool = True, end: float = 0.0) -> int:
    """
    Publish the bag's messages on their topics in log-time order, as raw CDR bytes.

    ``rate`` times real time (0: as fast as possible); from ``start`` seconds into the bag up to
    (not including) ``end`` seconds into it (0: to the end); ``/clock``
    (rosgraph_msgs/Clock) for ``use_sim_time`` nodes when ``clock``.
    """
    progress = progress and sys.stderr.isatty()
    from msg_adapters.fields import import_type
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from .player import publish_paced, wait_for_subscribers

    reader = _reader(path)
    rclpy.init()
    node = rclpy.create_node('modelerr_replay')
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if topics:
            missing = sorted(set(topics) - {c.topic for c in conns})
            if missing:
                have = ', '.join(sorted({c.topic for c in reader.connections}))
                raise DataError(f'bag {str(path)!r} has no topic {", ".join(missing)}; its '
                                f'topics: {have}')
        if not conns:
            raise DataError(f'bag {str(path)!r} has no topics to replay')
        qos = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)
        pubs = {}
        for c in conns:
            if c.topic not in pubs:
                pubs[c.topic] = node.create_publisher(import_type(c.msgtype), c.topic, qos)
        clock_pub = node.create_publisher(Clock, '/clock', 10) if clock else None
        wait_for_subscribers(pubs, wait_subscribers, wait_timeout)
        t0_bag = reader.start_time + int(start * 1e9)
        t1_bag = reader.start_time + int(end * 1e9) if end > 0 else reader.end_time + 1
        duration = max(1e-9, (min(reader.end_time, t1_bag) - t0_bag) * 1e-9)

        def show(stamp: int, n: int) -> None:
            print(f'\rreplay {(stamp - t0_bag) * 1e-9:8.1f} / {duration:.1f} s  {n} messages',
                  end='', file=sys.stderr, flush=True)
        items = ((stamp, conn.topic, bytes(raw))
                 for conn, stamp, raw in reader.messages(connections=conns)
                 if t0_bag <= stamp < t1_bag)
        n = publish_paced(pubs, items, t0_bag, rate, clock_pub, show if progress else None)
        if progress:
            print(f'\rreplay {duration:8.1f} / {duration:.1f} s  {n} messages: done',
                  file=sys.stderr, flush=True)
        return n
    finally:
        reader.close()
        node.destroy_node()
        rclpy.try_shutdown()


DEFAULT_RECORD_TOPICS = {
    '/modelerr/estimate': 'std_msgs/msg/String',
    '/modelerr/tolerances': 'std_msgs/msg/Float64MultiArray',
    '/modelerr/intervals': 'sensor_msgs/msg/JointState',
    '/modelerr/alarm': 'std_msgs/msg/Bool',
    '/modelerr/diagnosis': 'std_msgs/msg/String',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
LATCHED = ('/modelerr/estimate', '/modelerr/tolerances', '/modelerr/alarm',
           '/modelerr/diagnosis')


class _Received:
    """The messages received and not yet written: (topic, stamp ns, raw bytes), thread-safe."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self.lock = threading.Lock()
        self.items: list[tuple[str, int, bytes]] = []
        self.first = 0.0   # monotonic time of the first message (0: none yet)
        self.last = 0.0    # ... and of the last one
        self.written = 0   # messages written to the bag (kept if Ctrl-C stops the recording)

    def add(self, raw: bytes, topic: str) -> None:
        """Keep a message (a subscription's callback)."""
        now = time.monotonic()
        with self.lock:
            self.items.append((topic, self.node.get_clock().now().nanoseconds, raw))
            self.last = now
            if not self.first:
                self.first = now

    def take(self) -> list[tuple[str, int, bytes]]:
        """Return the messages kept so far and forget them."""
        with self.lock:
            items, self.items[:] = list(self.items), []
        return items


def _spin_recording(node: Any, received: _Received, drain: Callable[[], int],
                    stop: tuple[float, float, str | None], progress: bool, n_topics: int
                    ) -> None:
    """
    Spin ``node``, writing what arrives (``drain``), until a stop (``received.written`` counts).

    ``stop``: the duration, the idle time (after the first message) and the stop file.
    """
    import rclpy

    duration, idle, stop_file = stop
    t_start = time.monotonic()
    ready = False
    while rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.05)
        received.written += drain()
        if not ready and all(sub.get_publisher_count() > 0 for sub in node.subscriptions):
            ready = True   # a caller can start publishing now: nothing will be missed
            print(f'recording: a publisher matched on each of the {n_topics} '
                  'topics', flush=True)
        now = time.monotonic()
        if duration and now - t_start >= duration:
            break
        if idle and received.first and now - received.last >= idle:
            break
        if stop_file and Path(stop_file).exists():
            # drain what is already queued
            for _ in range(20):
                rclpy.spin_once(node, timeout_sec=0.02)
            received.written += drain()
            break
        if progress and int(now - t_start) != int(now - t_start - 0.05):
            print(f'\rrecorded {received.written} messages', end='', file=sys.stderr,
                  flush=True)


def record(out: str | Path, topics: dict[str, str] | None = None, duration: float = 0.0,
           storage: str = 'mcap', idle: float = 0.0, stop_file: str | None = None,
           progress: bool = True) -> int:
    """
    Record topics (name -> type) into a new bag: raw bytes, no re-encoding.

    Recording stops after ``duration`` s, after ``idle`` s without a message once the first one
    came, when ``stop_file`` appears, or on Ctrl-C.
    """
    from msg_adapters.fields import import_type
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import StoragePlugin
    from rosbags.typesys import Stores, get_typestore

    progress = progress and sys.stderr.isatty()
    topics = dict(DEFAULT_RECORD_TOPICS if topics is None else topics)
    p = Path(out)
    if p.exists():
        raise UsageError(f'{str(p)!r} exists: choose a new name for the bag')
    if storage not in STORAGES:
        raise UsageError(f'storage {storage!r} is unknown: use one of {STORAGES}')
    classes = {t: import_type(ty) for t, ty in topics.items()}
    typestore = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    rclpy.init()
    node = rclpy.create_node('modelerr_record')
    received = _Received(node)
    for t, cls in classes.items():
        durability = (DurabilityPolicy.TRANSIENT_LOCAL if t in LATCHED
                      else DurabilityPolicy.VOLATILE)
        qos = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=durability)
        node.create_subscription(cls, t, lambda raw, t=t: received.add(raw, t), qos, raw=True)
    try:
        with Writer(p, version=9, storage_plugin=plugin) as writer:
            conns = {t: writer.add_connection(t, ty, typestore=typestore)
                     for t, ty in topics.items()}
            crcs = _TopicCrcs()

            def drain() -> int:
                items = received.take()
                for topic, stamp, raw in items:
                    writer.write(conns[topic], stamp, raw)
                    crcs.add(topic, stamp, raw)
                return len(items)
            try:
                _spin_recording(node, received, drain, (duration, idle, stop_file), progress,
                                len(classes))
            finally:
                writer.set_custom_data(CRC_KEY, crcs.text())
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    for mfile in sorted(p.glob('*.mcap')):   # the chunk and summary CRCs (rosbags writes 0)
        _write_chunk_crcs(mfile)
    n = received.written
    if progress:
        print(f'\rrecorded {n} messages into {p}', file=sys.stderr, flush=True)
    return n
