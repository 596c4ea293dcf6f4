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

"""Records: one continuous recording of inputs and outputs on the model's sample grid."""

from __future__ import annotations

import csv
from dataclasses import dataclass
import io
from pathlib import Path
import re
from typing import Callable, Sequence
import warnings

import numpy as np
import numpy.typing as npt

from .errors import DataError, ShapeError
from .fileio import atomic_file, not_a_file, short
from .model import LinearModel

try:
    # the C parser of plain decimal lines (setup.py builds it when a compiler is there)
    from . import _kernels
except ImportError:  # pragma: no cover - installed without a compiler: numpy's reader
    _kernels = None

DT_RTOL = 1e-6
MAX_VALUE = 1e12   # magnitude of any time, input or output value


@dataclass(frozen=True)
class Record:
    """
    One continuous record sampled at the model's ``dt``.

    Attributes
    ----------
    time : ndarray, shape (N,)
    u : ndarray, shape (N, r)
    y : ndarray, shape (N, m)
    name : str

    """

    time: np.ndarray
    u: np.ndarray
    y: np.ndarray
    name: str = 'record'

    @property
    def N(self) -> int:  # noqa: N802
        """Return the number of samples."""
        return int(self.time.shape[0])


def _sample_bytes(rec: Record) -> bytes:
    """
    Return a record's samples (inputs and outputs, row by row) as bytes; -0.0 as 0.0.

    In single precision (7 significant digits): the same flight read from a bag (radians
    scaled to degrees) and from its CSV differs in the last bits only, and is the same record.
    """
    rows = np.hstack([rec.u.reshape(rec.N, -1), rec.y.reshape(rec.N, -1)]).astype(float)
    with np.errstate(over='ignore'):
        return np.ascontiguousarray((rows + 0.0).astype(np.float32) + np.float32(0.0)).tobytes()


def stretch_within(a: Record, b: Record) -> int | None:
    """
    Return the sample of ``b`` from which ``b`` holds every sample of ``a``, or None.

    Samples are compared by value to 7 significant digits (inputs and outputs, NaN equal to
    NaN), not by time or by file bytes: a copy with other line endings, a truncated copy, one
    shifted in time or the same flight from a bag is found. ``a`` must be no longer than
    ``b``; records of different widths are never within.
    """
    if a.N == 0 or a.N > b.N or a.u.shape[1:] != b.u.shape[1:] or a.y.shape[1:] != b.y.shape[1:]:
        return None
    row = (a.u.shape[1] + a.y.shape[1]) * 4           # bytes per sample (single precision)
    needle, hay = _sample_bytes(a), _sample_bytes(b)
    pos = hay.find(needle)
    while pos >= 0:                 # a match on a sample boundary, not inside a number
        if pos % row == 0:
            return pos // row
        pos = hay.find(needle, pos + 1)
    return None


def make_record(model: LinearModel, time: npt.ArrayLike, u: npt.ArrayLike, y: npt.ArrayLike,
                name: str = 'record', row_offset: int = 0, where: str | None = None
                ) -> Record:
    """
    Validate arrays against ``model`` and return a :class:`Record`.

    Parameters
    ----------
    model : LinearModel
        Gives the number of inputs and outputs and the sampling period ``dt``.
    time : array_like (N,)
        Sample times in seconds, increasing in steps of ``model.dt``.
    u : array_like (N, r)
        Inputs, one column per model input (a 1-D array when there is one input).
    y : array_like (N, m)
        Outputs, one column per model output (a 1-D array when there is one output).
    name : str
        Name of the record, kept in it and used in error messages.
    row_offset : int
        Added to sample indices in messages (a CSV file's header is line 1, its first data
        row line 2).
    where : str, optional
        What the messages call the record's source (default ``name``), e.g. its file.

    Raises
    ------
    ShapeError, DataError

    """
    t = np.array(time, dtype=float).reshape(-1)
    U = np.array(u, dtype=float)
    Y = np.array(y, dtype=float)
    N = t.shape[0]
    if U.ndim == 1 and model.r == 1:
        U = U.reshape(-1, 1)
    if Y.ndim == 1 and model.m == 1:
        Y = Y.reshape(-1, 1)
    if model.r == 0 and U.size == 0:
        U = np.zeros((N, 0))
    if U.shape != (N, model.r):
        raise ShapeError(f'{name}: u', (N, model.r), U.shape, 'one row per sample, one column '
                         'per model input')
    if Y.shape != (N, model.m):
        raise ShapeError(f'{name}: y', (N, model.m), Y.shape, 'one row per sample, one column '
                         'per model output')
    src = name if where is None else where
    if N < 2:
        raise DataError(f'{src}: {N} sample(s); a record needs at least 2')
    label = 'line' if row_offset else 'sample'
    _check_values(src, label, row_offset, ((t, 'time', ('time',)), (U, 'input', model.inputs),
                                           (Y, 'output', model.outputs)))
    steps = np.diff(t)
    back = steps <= 0
    if np.any(back):
        k = int(np.argmax(back)) + 1
        raise DataError(f'{src}: {label} {k + row_offset}: time {t[k]:.9g} does not increase '
                        f'(previous {t[k - 1]:.9g}); sort the data or split it into records')
    off = np.abs(steps - model.dt) > DT_RTOL * model.dt
    if np.any(off):
        k = int(np.argmax(off)) + 1
        raise DataError(f'{src}: {label} {k + row_offset}: time step {steps[k - 1]:.9g} s is '
                        f'not the model dt {model.dt:.9g} s; resample the data to dt or split '
                        'the record at the gap (nothing is resampled silently)')
    for arr in (t, U, Y):
        arr.setflags(write=False)
    return Record(time=t, u=U, y=Y, name=name)


def _check_values(src: str, label: str, row_offset: int, arrays) -> None:
    """Refuse a non-finite or too large value, naming the row (and the column when not finite)."""
    for arr, what, cols in arrays:
        bad = ~np.isfinite(arr) if arr.ndim == 1 else ~np.all(np.isfinite(arr), axis=1)
        if np.any(bad):
            k = int(np.argmax(bad))
            j = 0 if arr.ndim == 1 else int(np.argmax(~np.isfinite(arr[k])))
            raise DataError(f'{src}: {label} {k + row_offset}, column {cols[j]!r}: the {what} '
                            f'value {arr[k] if arr.ndim == 1 else arr[k, j]} is not finite; '
                            'remove or repair that row (no value is ever interpolated)')
        big = np.abs(arr) > MAX_VALUE
        if arr.ndim > 1:
            big = np.any(big, axis=1)
        if np.any(big):
            k = int(np.argmax(big))
            raise DataError(f'{src}: {label} {k + row_offset} has a {what} value larger than '
                            f'{MAX_VALUE:g} in magnitude; rescale the units or repair that row')


def read_csv(path: str | Path, model: LinearModel) -> Record:
    """
    Read a CSV record with header ``time,<inputs>,<outputs>`` in any column order.

    Extra columns are ignored. Every row must be at the model's ``dt``.

    Raises
    ------
    DataError
        Missing file or columns, a non-numeric cell, a bad row (named by its line number).

    """
    p = Path(path)
    why = not_a_file(p)
    if why is not None:
        if p.is_dir():
            why = ('is a folder without a bag in it (no metadata.yaml, .mcap or .db3): give a '
                   'CSV file or a rosbag2 folder')
        raise DataError(f'data file {short(str(p))} {why}')
    arr = _read_fast(p, model)
    if arr is not None:
        r = model.r
        return make_record(model, arr[:, 0], arr[:, 1:1 + r], arr[:, 1 + r:], name=p.stem,
                           row_offset=2, where=short(str(p)))
    try:
        rows, header = _read_rows(p, model)
    except UnicodeDecodeError as exc:
        raise DataError(f'{short(str(p))}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x}); '
                        'save the CSV as UTF-8') from None
    except csv.Error as exc:
        raise DataError(f'{short(str(p))}: not a readable CSV ({str(exc)[:80]})') from None
    if not rows:
        raise DataError(f'{p}: no data rows after the header')
    arr = np.array(rows)
    r = model.r
    return make_record(model, arr[:, 0], arr[:, 1:1 + r], arr[:, 1 + r:], name=p.stem,
                       row_offset=2, where=short(str(p)))


def _read_fast(p: Path, model: LinearModel) -> np.ndarray | None:
    """
    Return the needed columns of a plain all-numeric CSV by a C reader, or None.

    Only a file the row-by-row reader would accept with the same numbers takes this path: a
    header of plain names on the first line (no quotes), every data line with the header's
    number of numeric fields (the package's parser of plain decimals, or else numpy's reader,
    checks the count and every value). Anything else (text in
    an extra column, quotes, blank-cell rows, a decoding error, a bad line) returns None and
    :func:`_read_rows` reads the file again, with its checks and line-numbered messages.
    """
    try:
        raw = p.read_bytes()
        cut = raw.find(b'\n')
        first = raw[:max(cut, 0)].decode('utf-8-sig')
    except (UnicodeDecodeError, OSError):
        return None
    if cut < 0 or '"' in first or '\r' in first.rstrip('\r'):
        return None
    header = [h.strip() for h in first.rstrip('\r').split(',')]
    need = ('time',) + model.inputs + model.outputs
    if any(header.count(c) != 1 for c in need):
        return None
    cols = [header.index(c) for c in need]
    if _kernels is not None and cut < csv.field_size_limit():
        # plain decimal numbers only (what this package and most tools write): strtod, as
        # float() correctly rounded; any other line (nan, quotes, blank, another field
        # count, a byte that is not ASCII) declines, and numpy's reader takes the file
        out = np.empty((raw.count(b'\n') + 1, len(header)))
        k = _kernels.parse_csv(memoryview(raw)[cut + 1:], len(header), out)
        if k > 0:
            return out[:k, cols]
    ends = np.flatnonzero(np.frombuffer(raw, dtype=np.uint8) == 10)
    # a line longer than the csv module's field limit: let the row reader name it
    if max(int(ends[0]), int(np.diff(ends).max(initial=0)),
           len(raw) - 1 - int(ends[-1])) >= csv.field_size_limit():
        return None
    try:
        text = raw.decode('utf-8-sig')
    except UnicodeDecodeError:
        return None
    cut = text.find('\n')
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')     # 'no data': the row reader says it
            data = np.loadtxt(io.StringIO(text[cut + 1:], newline=''), dtype=float,
                              delimiter=',', comments=None, ndmin=2, quotechar=None)
    except ValueError:
        return None
    if data.shape[0] == 0 or data.shape[1] != len(header):
        return None
    return data[:, cols]


# The numbers a CSV reader (numpy's, the fast path's) takes: ASCII decimal digits with an
# optional sign, point and exponent, inf/infinity/nan (refused later as non-finite), blanks
# around. Not Python's other float() syntax: '1_5' (15), '١٢' (other scripts' digits).
_NUMBER = re.compile(r'[ \t]*[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?'
                     r'|inf|infinity|nan)[ \t]*', re.IGNORECASE)


def parse_decimal(text: str) -> float:
    """
    Return the number of ``text`` as a CSV reader takes it (see ``_NUMBER``).

    Raises
    ------
    ValueError
        For anything else, e.g. ``'1_5'`` or other scripts' digits, which ``float`` takes.

    """
    if not isinstance(text, str) or not _NUMBER.fullmatch(text):
        raise ValueError(f'{text!r} is not a decimal number')
    return float(text)


def _read_rows(p: Path, model: LinearModel) -> tuple[list[list[float]], list[str]]:
    """Header and the needed columns of every data row (UTF-8, a BOM is accepted)."""
    with p.open(newline='', encoding='utf-8-sig') as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DataError(f'{p}: the file is empty; expected a header line '
                            f'time,{",".join(model.inputs + model.outputs)}') from None
        need = ('time',) + model.inputs + model.outputs
        missing = [c for c in need if c not in header]
        if missing:
            raise DataError(f'{p}: column(s) {missing} missing from the header '
                            f'{short(header)}; the model {model.name!r} needs time, inputs '
                            f'{list(model.inputs)} and outputs {list(model.outputs)}')
        dup = [c for c in need if header.count(c) > 1]
        if dup:
            raise DataError(f'{p}: column(s) {dup} appear more than once in the header; keep '
                            'one column per signal')
        cols = [header.index(c) for c in need]
        rows: list[list[float]] = []
        for line, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise DataError(f'{p}: line {line} has {len(row)} fields, the header has '
                                f'{len(header)}')
            vals = []
            for c in cols:
                cell = row[c]
                if not _NUMBER.fullmatch(cell):
                    what = 'an empty cell' if not cell.strip() else f'{short(cell)}'
                    raise DataError(f'{p}: line {line}, column {header[c]!r} has {what}, not a '
                                    'number (decimal digits with an optional sign, point and '
                                    'exponent, e.g. -0.5 or 1.2e-3)')
                vals.append(float(cell))
            rows.append(vals)
    return rows, header


def write_csv(path: str | Path, columns: Sequence[str], data: npt.ArrayLike, *,
              progress: Callable[[int, int], None] | None = None) -> None:
    """
    Write a table with a header line; floats with full precision (``repr``).

    The file is written atomically (a temporary file renamed over ``path``). ``progress(rows
    written, rows)`` (optional) is called after every block of 65536 rows.
    """
    arr = np.asarray(data, dtype=float)
    with atomic_file(path) as fh:
        w = csv.writer(fh)
        w.writerow(list(columns))
        # repr of Python floats (tolist, a block at a time), not of numpy scalars one by one
        row = w.writerow
        for start in range(0, arr.shape[0], 65536):
            for r in arr[start:start + 65536].tolist():
                row(map(repr, r))
            if progress is not None:
                progress(min(start + 65536, arr.shape[0]), arr.shape[0])


def write_npz(path: str | Path, columns: Sequence[str], data: npt.ArrayLike) -> None:
    """
    Write a table as an uncompressed NumPy archive: one float64 array per column, by name.

    The binary counterpart of :func:`write_csv` (the same columns and the same numbers, exact),
    tens of times faster to write and read (``numpy.load(path)['q_lower']``). Written
    atomically.
    """
    arr = np.asarray(data, dtype=float)
    names = list(columns)
    if arr.ndim != 2 or arr.shape[1] != len(names):
        raise ShapeError('table', (arr.shape[0] if arr.ndim else 0, len(names)), arr.shape)
    if len(set(names)) != len(names):
        raise DataError(f'table columns {names} are not unique')
    with atomic_file(path, binary=True) as fh:
        # numpy's stubs type savez's **kwds against its allow_pickle keyword too
        np.savez(fh, **{name: np.ascontiguousarray(arr[:, k])  # type: ignore[arg-type]
                        for k, name in enumerate(names)})


def write_record_csv(path: str | Path, model: LinearModel, rec: Record) -> None:
    """Write a record in the CSV format :func:`read_csv` reads."""
    cols = ('time',) + model.inputs + model.outputs
    write_csv(path, cols, np.column_stack([rec.time, rec.u, rec.y]))
