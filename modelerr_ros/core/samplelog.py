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
is rewritten. A write cut short (power loss, kill) leaves a torn last block: its length or
CRC does not match, and the reader ignores it and anything after it (the samples of that one
write are lost, nothing before them). The next append truncates the torn tail first. After a
reset (the node forgot its samples) the file is rewritten whole, atomically.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import struct
from typing import Any, Sequence
import zlib

import numpy as np

from .errors import EstimateError
from .fileio import atomic_file
from .model import LinearModel
from .records import DT_RTOL, Record

LOG_FORMAT = 'modelerr-samples-log/1'
MAGIC = b'MODELERR-SAMPLES-LOG/1\n\0'
_HEAD = struct.Struct('<II')           # meta length, crc32
_BLOCK = struct.Struct('<4sII')        # tag, payload length, crc32
_TAG = b'SBLK'
MAX_BLOCK_BYTES = 1 << 31


def log_path(estimate_path: str | Path) -> Path:
    """Return the node's samples file beside an estimate (``est.json`` -> ``est.samples.bin``)."""
    p = Path(estimate_path)
    return p.with_name(p.stem + '.samples.bin')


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


def read_log(path: str | Path, model: LinearModel
             ) -> tuple[list[tuple[Record, np.ndarray, int]], int, int]:
    """
    Read a samples log; check it fits ``model``.

    Returns
    -------
    records : list of (Record, x0, warmup)
    valid : int
        Bytes of whole blocks (the header included): where the next block goes.
    ignored : int
        Bytes after them (a torn or corrupt last write), not read.

    Raises
    ------
    EstimateError
        Not such a file, another model, or blocks that do not continue their records.

    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise EstimateError(f'samples file {str(p)!r} not found') from None
    except OSError as exc:
        raise EstimateError(f'samples file {str(p)!r} is unreadable ({exc})') from None
    where = f'samples file {str(p)!r}'
    if not raw.startswith(MAGIC) or len(raw) < len(MAGIC) + _HEAD.size:
        raise EstimateError(f'{where} is not a modelerr samples log (no header); delete it '
                            'to start learning afresh')
    off = len(MAGIC)
    n_meta, crc = _HEAD.unpack_from(raw, off)
    off += _HEAD.size
    meta_b = raw[off:off + n_meta]
    if len(meta_b) != n_meta or zlib.crc32(meta_b) != crc:
        raise EstimateError(f'{where}: damaged header; delete it to start learning afresh')
    meta = json.loads(meta_b.decode())
    off += n_meta
    if meta.get('format') != LOG_FORMAT:
        raise EstimateError(f'{where}: format {meta.get("format")!r}, expected {LOG_FORMAT!r}')
    if (meta.get('inputs') != list(model.inputs) or meta.get('outputs') != list(model.outputs)
            or abs(float(meta.get('dt', 0)) - model.dt) > DT_RTOL * model.dt):
        raise EstimateError(f'{where} is for model {meta.get("model")!r} (inputs '
                            f'{meta.get("inputs")}, outputs {meta.get("outputs")}, dt '
                            f'{meta.get("dt")}), not for {model.name!r}')
    width = 1 + model.r + model.m
    recs: list[dict[str, Any]] = []
    while off + _BLOCK.size <= len(raw):
        tag, size, crc = _BLOCK.unpack_from(raw, off)
        body = raw[off + _BLOCK.size:off + _BLOCK.size + size]
        if tag != _TAG or len(body) != size or zlib.crc32(body) != crc:
            break                     # a torn (or damaged) write: it and what follows
        (n_head,) = struct.unpack_from('<I', body, 0)
        head = json.loads(body[4:4 + n_head].decode())
        data = np.frombuffer(body, dtype='<f8', offset=4 + n_head).reshape(-1, width)
        k, start = int(head['record']), int(head['start'])
        if data.shape[0] != int(head['count']):
            raise EstimateError(f'{where}: a block of record {k} holds {data.shape[0]} samples, '
                                f'its header says {head["count"]}')
        if k == len(recs) and start == 0:
            recs.append({'name': str(head['name']), 'x0': np.array(head['x0'], dtype=float),
                         'warmup': int(head['warmup']), 'parts': [data], 'count': 0})
        elif not (k < len(recs) and start == recs[k]['count']):
            raise EstimateError(f'{where}: a block for record {k} at sample {start} does not '
                                'continue the records before it; delete the file to start '
                                'learning afresh')
        else:
            recs[k]['parts'].append(data)
        recs[k]['count'] += data.shape[0]
        off += _BLOCK.size + size
    out = []
    for rec in recs:
        data = np.concatenate(rec['parts']) if len(rec['parts']) > 1 else rec['parts'][0]
        data = np.array(data, dtype=float)
        out.append((Record(time=data[:, 0], u=data[:, 1:1 + model.r],
                           y=data[:, 1 + model.r:], name=rec['name']),
                    rec['x0'], rec['warmup']))
    return out, off, len(raw) - off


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
        self.appends = 0
        self.rewrites = 0

    def adopt(self, rows: Sequence[Any], valid: int) -> None:
        """Take the records just read from this file (:func:`read_log`) as written."""
        self._written = {int(r.key): (i, r.record.N, float(r.record.time[0]))
                         for i, r in enumerate(rows)}
        self._end = int(valid)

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
        self._written = written
        self._end = len(data)
        self.rewrites += 1
        return len(data)
