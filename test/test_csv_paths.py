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

"""The CSV fast path (numpy's C reader) against the row reader: the same arrays or errors."""

from modelerr_ros.core import records
from modelerr_ros.core.errors import DataError
import numpy as np
import pytest

HEADER = 'time,u1,u2,y1,y2'


def _body(n=6, fmt=repr, end='\n'):
    rng = np.random.default_rng(5)
    rows = [[0.1 * k, *rng.standard_normal(4) * 10.0 ** rng.integers(-8, 8, 4)]
            for k in range(n)]
    return end.join(','.join(fmt(float(v)) for v in r) for r in rows)


# files the fast path reads (plain numbers): they must equal the row reader bit for bit
WELL_FORMED = [
    ('repr', HEADER + '\n' + _body() + '\n'),
    ('crlf', HEADER + '\r\n' + _body(end='\r\n') + '\r\n'),
    ('no-final-newline', HEADER + '\n' + _body()),
    ('exponents', HEADER + '\n' + _body(fmt=lambda v: f'{v:.6e}') + '\n'),
    ('seventeen-digits', HEADER + '\n' + _body(fmt=lambda v: f'{v:.17g}') + '\n'),
    ('signs-and-dots', HEADER + '\n0,+1,-0,.5,5.\n0.1,1E+2,-1e-2,007,-.25\n'),
    ('spaces-in-cells', HEADER + '\n0, 1,0 ,0.1,0.2\n0.1,1,0,0.1,0.2\n'),
    ('columns-reordered', 'y2,time,u2,y1,u1\n0.2,0,0,0.1,1\n0.2,0.1,0,0.1,1\n'),
    ('extra-numeric-column', HEADER + ',z\n0,1,0,0.1,0.2,9\n0.1,1,0,0.1,0.2,9\n'),
    ('bom', '\ufeff' + HEADER + '\n0,1,0,0.1,0.2\n0.1,1,0,0.1,0.2\n'),
]

# files the fast path must hand to the row reader, or whose values the checks reject: the
# outcome (the error, or the arrays; blank lines, quotes, a lone CR are the row reader's to
# accept) is the row reader's
NOT_PLAIN = [
    ('blank-line', HEADER + '\n0,1,0,0.1,0.2\n\n0.1,1,0,0.1,0.2\n', 'ok'),
    ('blank-cells-line', HEADER + '\n0,1,0,0.1,0.2\n,,,,\n0.1,1,0,0.1,0.2\n', 'ok'),
    ('short-line', HEADER + '\n0,1,0,0.1,0.2\n0.1,1\n', 'error'),
    ('long-line', HEADER + '\n0,1,0,0.1,0.2\n0.1,1,0,0.1,0.2,7\n', 'error'),
    ('empty-cell', HEADER + '\n0,1,0,0.1,0.2\n0.1,1,,0.1,0.2\n', 'error'),
    ('text-cell', HEADER + '\n0,1,0,0.1,0.2\n0.1,one,0,0.1,0.2\n', 'error'),
    ('text-extra-column', HEADER + ',note\n0,1,0,0.1,0.2,ok\n0.1,1,0,0.1,0.2,fine\n', 'ok'),
    ('quoted', HEADER + '\n"0",1,0,0.1,0.2\n0.1,1,0,0.1,0.2\n', 'ok'),
    ('quoted-header', '"time",u1,u2,y1,y2\n0,1,0,0.1,0.2\n0.1,1,0,0.1,0.2\n', 'ok'),
    ('nan', HEADER + '\n0,1,0,0.1,0.2\n0.1,1,0,nan,0.2\n', 'error'),
    ('inf', HEADER + '\n0,1,0,0.1,0.2\n0.1,inf,0,0.1,0.2\n', 'error'),
    # Python's float() reads '1_0' as 10; a CSV reader does not: refused by both paths
    ('underscore', HEADER + '\n0,1,0,0.1,0.2\n0.1,1_0,0,0.1,0.2\n', 'error'),
    ('lone-cr', HEADER + '\n0,1,0,0.1,0.2\r0.1,1,0,0.1,0.2\n', 'ok'),
    ('cr-inside-cell', HEADER + '\n0,1,0\r,0.1,0.2\n0.1,1,0,0.1,0.2\n', 'error'),
    ('time-back', HEADER + '\n0,1,0,0.1,0.2\n0.1,1,0,0.1,0.2\n0.05,1,0,0.1,0.2\n', 'error'),
    ('wrong-step', HEADER + '\n0,1,0,0.1,0.2\n0.25,1,0,0.1,0.2\n', 'error'),
    ('huge-value', HEADER + '\n0,1,0,0.1,0.2\n0.1,1,0,1e13,0.2\n', 'error'),
    ('missing-column', 'time,u1,y1,y2\n0,1,0,0\n0.1,1,0,0\n', 'error'),
    ('duplicate-column', HEADER + ',y1\n0,1,0,0.1,0.2,3\n0.1,1,0,0.1,0.2,3\n', 'error'),
    ('header-only', HEADER + '\n', 'error'),
    ('empty', '', 'error'),
    ('one-row', HEADER + '\n0,1,0,0.1,0.2\n', 'error'),
    ('nul-byte', HEADER + '\n0,1,0,0.1,0.2\n0.1,1,0\x00,0.1,0.2\n', 'error'),
]


def _outcome(path, model):
    """Return ('ok', time, u, y) or ('error', message) of reading ``path``."""
    try:
        rec = records.read_csv(path, model)
    except DataError as exc:
        return ('error', str(exc))
    return ('ok', rec.time, rec.u, rec.y)


def _row_reader_outcome(path, model, monkeypatch):
    with monkeypatch.context() as m:
        m.setattr(records, '_read_fast', lambda p, model: None)
        return _outcome(path, model)


def _same(a, b):
    if a[0] != b[0] or a[0] == 'error':
        return a == b
    return all(x.shape == y.shape and np.array_equal(x.view(np.uint64), y.view(np.uint64))
               for x, y in zip(a[1:], b[1:]))


@pytest.mark.parametrize('text', [t for _, t in WELL_FORMED], ids=[i for i, _ in WELL_FORMED])
def test_fast_path_equals_row_reader_bit_for_bit(tmp_path, small_model, monkeypatch, text):
    p = tmp_path / 'd.csv'
    p.write_bytes(text.encode('utf-8'))
    assert records._read_fast(p, small_model) is not None     # the fast path takes it
    fast, rows = _outcome(p, small_model), _row_reader_outcome(p, small_model, monkeypatch)
    assert fast[0] == 'ok', fast
    assert _same(fast, rows)


@pytest.mark.parametrize('text,expect', [c[1:] for c in NOT_PLAIN], ids=[c[0] for c in NOT_PLAIN])
def test_not_plain_gives_the_row_readers_outcome(tmp_path, small_model, monkeypatch, text,
                                                 expect):
    p = tmp_path / 'd.csv'
    p.write_bytes(text.encode('utf-8'))
    got, want = _outcome(p, small_model), _row_reader_outcome(p, small_model, monkeypatch)
    assert _same(got, want), (got, want)
    assert want[0] == expect, want


def test_flight_sized_file_equals_row_reader(tmp_path, small_model, monkeypatch):
    """A long record written by write_record_csv reads back the same by both paths."""
    rng = np.random.default_rng(11)
    N = 20000
    rec = records.make_record(small_model, np.arange(N) * small_model.dt,
                              rng.standard_normal((N, 2)), rng.standard_normal((N, 2)) * 1e-3)
    p = tmp_path / 'long.csv'
    records.write_record_csv(p, small_model, rec)
    fast, rows = _outcome(p, small_model), _row_reader_outcome(p, small_model, monkeypatch)
    assert fast[0] == 'ok' and _same(fast, rows)
    np.testing.assert_array_equal(fast[3], rec.y)               # and the values written
