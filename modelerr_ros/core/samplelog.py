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

r"""
The estimator node's samples file: append-only, safe against a crash in mid-write.

``<name>.samples.bin`` beside the estimate file ``<name>.json``. A header, then blocks:

- header: the 24-byte magic ``MODELERR-SAMPLES-LOG/1\\n\\0``, the length and CRC-32 of a JSON
  object (format, model name, inputs, outputs, dt), the JSON (UTF-8). Written once, atomically
  (a temporary file renamed), so it is never torn.
- block: ``b'SBLK'``, the payload's length and CRC-32 (little-endian uint32 each), the payload:
  the length of a JSON object (uint32), the JSON (``record``: its index in the file, ``name``,
  ``x0``, ``warmup``, ``start``: the index of the block's first sample in its record,
  ``count``), then ``count`` rows of ``1 + r + m`` little-endian float64 (time, inputs,
  outputs; NaN: a missing output or one not learned).

A solve appends one block per record with new samples (then flush and fsync); nothing written
is rewritten. A write cut short (power loss, kill) leaves a torn last block: its length runs
past the end of the file; the reader ignores it (the samples of that one write are lost,
nothing before them) and the next append truncates it. A damaged block elsewhere (its CRC
does not match) loses that block only: the reader looks for the next intact block (tag,
length and CRC right) and goes on; a damaged header is passed over the same way. Such a file
is not appended to: the next write keeps it aside whole (``<file>.damaged``) and writes a new
one. After a reset (the node forgot its samples) the file is rewritten whole, atomically.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import os
from pathlib import Path
import shutil
import struct
from typing import Any, Sequence
import zlib

import numpy as np

from .errors import EstimateError, ModelerrError
from .fileio import atomic_file
from .initial import estimate_x0, warmup_samples
from .model import LinearModel
from .records import DT_RTOL, Record

LOG_FORMAT = 'modelerr-samples-log/1'
MAGIC = b'MODELERR-SAMPLES-LOG/1\n\0'
_HEAD = struct.Struct('<II')           # meta length, crc32
_BLOCK = struct.Struct('<4sII')        # tag, payload length, crc32
_TAG = b'SBLK'
MAX_BLOCK_BYTES = 1 << 31


def log_path(estimate_path: str | Path) -> Path:
    """
    Return the node's samples file beside an estimate (``est.json`` -> ``est.samples.bin``).

    Another suffix stays in the name (``est.txt`` -> ``est.txt.samples.bin``), as for
    :func:`modelerr_ros.core.stream.samples_path`.
    """
    p = Path(estimate_path)
    return p.with_name((p.stem if p.suffix == '.json' else p.name) + '.samples.bin')


def _meta(model: LinearModel) -> dict[str, Any]:
    return {'format': LOG_FORMAT, 'model': model.name, 'inputs': list(model.inputs),
            'outputs': list(model.outputs), 'dt': model.dt}


def _header(model: LinearModel) -> bytes:
    meta = json.dumps(_meta(model)).encode()
    return MAGIC + _HEAD.pack(len(meta), zlib.crc32(meta)) + meta


def _block(index: int, name: str, x0: np.ndarray, warmup: int, start: int, t: np.ndarray,
           u: np.ndarray, y: np.ndarray) -> bytes:
    head = json.dumps({'record': int(index), 'name': str(name),
                       'x0': [float(v) for v in np.asarray(x0, dtype=float)],
                       'warmup': int(warmup), 'start': int(start),
                       'count': int(t.shape[0])}).encode()
    data = np.concatenate([np.asarray(t, dtype='<f8').reshape(-1, 1),
                           np.asarray(u, dtype='<f8').reshape(t.shape[0], -1),
                           np.asarray(y, dtype='<f8').reshape(t.shape[0], -1)], axis=1)
    payload = struct.pack('<I', len(head)) + head + np.ascontiguousarray(data, '<f8').tobytes()
    return _BLOCK.pack(_TAG, len(payload), zlib.crc32(payload)) + payload


@dataclass(frozen=True)
class Lost:
    """A stretch of the file that could not be used, and the samples known to be in it."""

    offset: int                   # first byte of the stretch
    size: int                     # its bytes
    what: str                     # 'header', 'block' (damaged), 'torn' (a write cut short)
    samples: tuple[tuple[str, int, int], ...] = ()  # (record name, first sample, count)


@dataclass(frozen=True)
class LogScan:
    """
    What :func:`scan_log` found in a samples file.

    Attributes
    ----------
    records : list of (Record, x0, warmup)
        Every sample of an intact block. A record that lost a block in its middle goes on
        as a record of its own after the gap, started mid-flight (initial state fitted to a
        warm-up, or the observer's settling).
    valid : int
        End of the last intact block (the header included).
    ignored : int
        Bytes in damaged or torn stretches, not used.
    lost : tuple of Lost
        Those stretches, in file order.
    appendable : bool
        True when the only damage is a write cut short at the end: the next write may cut it
        off and append. False when intact blocks follow a damaged one (or the header is
        damaged): the next write keeps the file aside and writes a new one.

    """

    records: list
    valid: int
    ignored: int
    lost: tuple[Lost, ...] = ()
    appendable: bool = True

    @property
    def samples_lost(self) -> int:
        """Return the samples known lost (a damaged record's later blocks tell how many)."""
        return sum(c for lo in self.lost for _, _, c in lo.samples)

    def describe(self, path: str | Path) -> str:
        """Return one line on what was lost, or '' when nothing was."""
        if not self.lost:
            return ''
        parts = []
        for lo in self.lost:
            kind = {'header': 'a damaged header', 'block': 'a damaged block',
                    'torn': 'a write cut short'}[lo.what]
            known = ', '.join(f'{c} samples of record {n!r} from sample {s}'
                              for n, s, c in lo.samples)
            parts.append(f'{kind} ({lo.size} bytes at byte {lo.offset}'
                         + (f'; {known}' if known else '') + ')')
        kept = sum(r.N for r, *_ in self.records)
        unknown = sum(1 for lo in self.lost if lo.what != 'header' and not lo.samples)
        more = (f' (and those of {unknown} stretch(es) no later block tells the size of)'
                if unknown else '')
        return (f'samples file {str(path)!r}: skipped ' + '; '.join(parts)
                + f'; {self.samples_lost} samples known lost{more}, {kept} samples of intact '
                + 'blocks resumed'
                + ('' if self.appendable else
                   ' (the file is kept aside as '
                   f'{damaged_copy_name(Path(path)).name} at the next write)'))


def damaged_copy_name(path: Path, suffix: str = '.damaged') -> Path:
    """Return the first unused ``<file>.damaged``, ``<file>.damaged.2``, ... beside ``path``."""
    cand = path.with_name(path.name + suffix)
    k = 2
    while os.path.lexists(cand):
        cand = path.with_name(f'{path.name}{suffix}.{k}')
        k += 1
    return cand


def _parse_block(raw: bytes, off: int,
                 width: int) -> tuple[dict[str, Any], np.ndarray, int] | None:
    """Return (head, data, end) of an intact block at ``off``, else None."""
    if raw[off:off + 4] != _TAG or off + _BLOCK.size > len(raw):
        return None
    _, size, crc = _BLOCK.unpack_from(raw, off)
    end = off + _BLOCK.size + size
    if end > len(raw) or size < 4:
        return None
    body = raw[off + _BLOCK.size:end]
    if zlib.crc32(body) != crc:
        return None
    try:
        (n_head,) = struct.unpack_from('<I', body, 0)
        head = json.loads(body[4:4 + n_head].decode())
        k, start, count = int(head['record']), int(head['start']), int(head['count'])
        str(head['name']), int(head['warmup'])
        x0 = np.array(head['x0'], dtype=float)
    except (ValueError, KeyError, TypeError, struct.error, UnicodeDecodeError):
        return None
    if (len(body) - 4 - n_head) % 8 or (len(body) - 4 - n_head) // 8 != count * width \
            or k < 0 or start < 0 or x0.ndim != 1:
        return None           # another model's layout (or a header that is not ours)
    data = np.frombuffer(body, dtype='<f8', offset=4 + n_head).reshape(-1, width)
    return head, data, end


def _resync(raw: bytes, off: int, width: int) -> int:
    """Return the offset of the next intact block at or after ``off`` (len(raw): none)."""
    while True:
        off = raw.find(_TAG, off)
        if off < 0:
            return len(raw)
        if _parse_block(raw, off, width) is not None:
            return off
        off += 1


def _torn(raw: bytes, off: int) -> bool:
    """
    Tell whether the bytes from ``off`` to the end are one write cut short.

    Not when they are a whole block whose length field was changed: its CRC-32 matches the
    bytes there are. That block is damaged, not torn, and the file is kept, never cut.
    """
    rest = len(raw) - off
    if rest < _BLOCK.size:
        n = min(rest, len(_TAG))
        return raw[off:off + n] == _TAG[:n]
    tag, size, crc = _BLOCK.unpack_from(raw, off)
    if tag != _TAG or _BLOCK.size + size <= rest:
        return False
    return zlib.crc32(raw[off + _BLOCK.size:]) != crc


def _segments(raw: bytes, off: int, width: int, where: str, lost: list[Lost]
              ) -> tuple[list[dict[str, Any]], int]:
    """
    Return the runs of intact blocks that continue each other, and the last intact end.

    From ``off`` on; damaged stretches are appended to ``lost``.
    """
    segs: list[dict[str, Any]] = []           # runs of blocks that continue each other
    ends: dict[int, tuple[int, dict[str, Any] | None]] = {}  # record -> (samples up to, seg)
    names: dict[int, str] = {}
    valid = off
    pending: Lost | None = None
    while off < len(raw):
        got = _parse_block(raw, off, width)
        if got is None:
            nxt = _resync(raw, off + 1, width)
            pending = Lost(off, nxt - off, 'torn' if nxt == len(raw) and _torn(raw, off)
                           else 'block')
            lost.append(pending)
            off = nxt
            continue
        head, data, end = got
        k, start = int(head['record']), int(head['start'])
        names.setdefault(k, str(head['name']))
        seen, seg = ends.get(k, (0, None))
        if start < seen:
            raise EstimateError(f'{where}: a block for record {k} at sample {start} repeats '
                                f'samples before {seen}; delete the file to start learning '
                                'afresh')
        if seg is not None and start == seen:
            seg['parts'].append(data)
        elif start > seen and pending is None:
            raise EstimateError(f'{where}: a block for record {k} at sample {start} does not '
                                'continue the records before it; delete the file to start '
                                'learning afresh')
        else:
            if start > seen and pending is not None:
                lost[-1] = pending = Lost(pending.offset, pending.size, pending.what,
                                          pending.samples + ((names[k], seen, start - seen),))
            seg = {'key': k, 'name': str(head['name']), 'x0': np.array(head['x0'], dtype=float),
                   'warmup': int(head['warmup']), 'start': start, 'parts': [data]}
            segs.append(seg)
        ends[k] = (start + data.shape[0], seg)
        off = valid = end
    segs.sort(key=lambda s: (s['key'], s['start']))
    return segs, valid


def _segment_rows(seg: dict[str, Any], model: LinearModel, gap_warmup: int | None
                  ) -> tuple[Record, np.ndarray, int]:
    """
    Return a run's record, start state and warm-up.

    A run after a lost block starts mid-flight: its start state is fitted to its warm-up.
    """
    data = np.array(np.concatenate(seg['parts']), dtype=float)
    rec = Record(time=data[:, 0], u=data[:, 1:1 + model.r], y=data[:, 1 + model.r:],
                 name=seg['name'] if seg['start'] == 0 else
                 f'{seg["name"]}@{seg["start"]}')
    if seg['start'] == 0:
        return rec, seg['x0'], seg['warmup']
    warm = gap_warmup
    if warm is None:
        warm = 0 if model.observer is not None else warmup_samples(model.dt, 20.0)
    warm = min(int(warm), rec.N)
    x0 = model.x0
    if warm:
        try:
            x0 = estimate_x0(model, rec.u[:warm], rec.y[:warm])
        except ModelerrError:
            pass          # no output in the warm-up: from the model's x0
    return rec, np.array(x0, dtype=float), warm


def scan_log(path: str | Path, model: LinearModel, gap_warmup: int | None = None) -> LogScan:
    """
    Read a samples log, passing over damaged stretches; check it fits ``model``.

    Every block carries its length and CRC-32, so a damaged block is found and only it is
    lost: the reader looks for the next intact block after it (its tag, length and CRC all
    right) and goes on. A damaged header is passed over the same way (the blocks are read
    with ``model``'s layout; those of another model do not fit it).

    Parameters
    ----------
    path : path
        The file (:func:`log_path`).
    model : LinearModel
        The node's model: the file's inputs, outputs and dt must be its.
    gap_warmup : int, optional
        Warm-up (samples) of a record's samples after a lost block, which start mid-flight
        (default: none with an observer, else 20 s of samples).

    Raises
    ------
    EstimateError
        Not such a file, another model, or intact blocks that contradict each other.

    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise EstimateError(f'samples file {str(p)!r} not found') from None
    except OSError as exc:
        raise EstimateError(f'samples file {str(p)!r} is unreadable ({exc})') from None
    where = f'samples file {str(p)!r}'
    width = 1 + model.r + model.m
    lost: list[Lost] = []
    off = _header_end(raw, where, model)
    if off is None:               # a damaged header: the first intact block, if any
        off = _resync(raw, 0, width)
        if off == len(raw):
            raise EstimateError(f'{where} is not a modelerr samples log (no header, no intact '
                                'block); delete it to start learning afresh')
        lost.append(Lost(0, off, 'header'))
    segs, valid = _segments(raw, off, width, where, lost)
    out = [_segment_rows(seg, model, gap_warmup) for seg in segs]
    ignored = sum(lo.size for lo in lost)
    appendable = all(lo.what == 'torn' for lo in lost)
    return LogScan(out, valid, ignored, tuple(lost), appendable)


def _header_end(raw: bytes, where: str, model: LinearModel) -> int | None:
    """Return where the blocks start after an intact header (None: the header is damaged)."""
    if not raw.startswith(MAGIC) or len(raw) < len(MAGIC) + _HEAD.size:
        return None
    off = len(MAGIC)
    n_meta, crc = _HEAD.unpack_from(raw, off)
    off += _HEAD.size
    meta_b = raw[off:off + n_meta]
    if len(meta_b) != n_meta or zlib.crc32(meta_b) != crc:
        return None
    meta = json.loads(meta_b.decode())
    if meta.get('format') != LOG_FORMAT:
        raise EstimateError(f'{where}: format {meta.get("format")!r}, expected {LOG_FORMAT!r}')
    if (meta.get('inputs') != list(model.inputs) or meta.get('outputs') != list(model.outputs)
            or abs(float(meta.get('dt', 0)) - model.dt) > DT_RTOL * model.dt):
        raise EstimateError(f'{where} is for model {meta.get("model")!r} (inputs '
                            f'{meta.get("inputs")}, outputs {meta.get("outputs")}, dt '
                            f'{meta.get("dt")}), not for {model.name!r}')
    return off + n_meta


def read_log(path: str | Path, model: LinearModel
             ) -> tuple[list[tuple[Record, np.ndarray, int]], int, int]:
    """
    Read a samples log (:func:`scan_log`); check it fits ``model``.

    Returns
    -------
    records : list of (Record, x0, warmup)
    valid : int
        Bytes up to the end of the last intact block (the header included).
    ignored : int
        Bytes of damaged or torn stretches, not used.

    Raises
    ------
    EstimateError
        Not such a file, another model, or blocks that contradict each other.

    """
    scan = scan_log(path, model)
    return scan.records, scan.valid, scan.ignored


class SampleLog:
    """
    Writer of a samples log: the first write creates it, later ones append what is new.

    Parameters
    ----------
    path : path
        The file (:func:`log_path`).
    model : LinearModel

    """

    def __init__(self, path: str | Path, model: LinearModel) -> None:
        self.path = Path(path)
        self.model = model
        self._written: dict[int, tuple[int, int, float]] = {}  # key -> index, count, t0
        self._end: int | None = None          # bytes of whole blocks; None: rewrite first
        self._keep_aside: str | None = None   # keep the file under this suffix at a rewrite
        self.kept: Path | None = None         # where the damaged file was kept
        self.appends = 0
        self.rewrites = 0

    def adopt(self, rows: Sequence[Any], valid: int, appendable: bool = True) -> None:
        """
        Take the records just read from this file (:func:`scan_log`) as written.

        With ``appendable`` False (intact blocks after a damaged one), the next write keeps
        the file as it is under :func:`damaged_copy_name` and writes a new one: nothing that
        was in the file is cut off or written over.
        """
        self._written = {int(r.key): (i, r.record.N, float(r.record.time[0]))
                         for i, r in enumerate(rows)}
        self._end = int(valid) if appendable else None
        self._keep_aside = None if appendable else '.damaged'

    def keep_aside(self, suffix: str) -> None:
        """Keep the file as it is under ``<file><suffix>`` (numbered) at the next rewrite."""
        self._keep_aside = suffix

    def write(self, rows: Sequence[Any]) -> int:
        """
        Write the samples of ``rows`` (RecordRows) not yet in the file; return bytes written.

        Appends a block per record with new samples when the rows continue what the file
        holds; otherwise (the first write, after a reset, another file in its place) writes
        the file whole, atomically.
        """
        if self._end is None or not self._continues(rows) or not self._intact():
            return self._rewrite(rows)
        parts = []
        written = dict(self._written)
        for r in rows:
            key, rec = int(r.key), r.record
            index, done, _ = written.get(key, (len(written), 0, float(rec.time[0])))
            if rec.N > done:
                parts.append(_block(index, rec.name, r.x0, r.warmup, done, rec.time[done:],
                                    rec.u[done:], rec.y[done:]))
                written[key] = (index, rec.N, float(rec.time[0]))
        if not parts:
            return 0
        data = b''.join(parts)
        with open(self.path, 'r+b') as fh:
            fh.seek(self._end)
            fh.write(data)
            fh.truncate()             # a torn tail of an earlier write goes
            fh.flush()
            os.fsync(fh.fileno())
        self._end += len(data)
        self._written = written
        self.appends += 1
        return len(data)

    def _continues(self, rows: Sequence[Any]) -> bool:
        keys = {int(r.key) for r in rows}
        if not set(self._written) <= keys:
            return False              # a record written is gone: a reset
        for r in rows:
            w = self._written.get(int(r.key))
            if w is not None and (r.record.N < w[1] or float(r.record.time[0]) != w[2]):
                return False
        return True

    def _intact(self) -> bool:
        try:
            return self.path.stat().st_size >= (self._end or 0)
        except OSError:
            return False

    def _rewrite(self, rows: Sequence[Any]) -> int:
        parts = [_header(self.model)]
        written = {}
        for i, r in enumerate(rows):
            rec = r.record
            parts.append(_block(i, rec.name, r.x0, r.warmup, 0, rec.time, rec.u, rec.y))
            written[int(r.key)] = (i, rec.N, float(rec.time[0]))
        data = b''.join(parts)
        with atomic_file(self.path, binary=True) as fh:
            fh.write(data)
            fh.flush()
            if self._keep_aside is not None and self.path.exists():
                self.kept = damaged_copy_name(self.path, self._keep_aside)
                try:
                    os.link(self.path, self.kept)      # the old bytes, no copy
                except OSError:
                    shutil.copy2(self.path, self.kept)
                self._keep_aside = None
        self._written = written
        self._end = len(data)
        self.rewrites += 1
        return len(data)
