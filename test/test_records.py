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

"""CSV records: a table of bad data, each with its clear error (row numbers named)."""

from modelerr_ros.core.errors import DataError, ShapeError
from modelerr_ros.core.records import make_record, read_csv, write_record_csv
import numpy as np
import pytest

HEADER = 'time,u1,u2,y1,y2\n'
GOOD = ['0.0,1,0,0.1,0.2', '0.1,1,0,0.1,0.2', '0.2,1,0,0.1,0.2', '0.3,1,0,0.1,0.2']


def _rows(*changes):
    rows = list(GOOD)
    for i, text in changes:
        rows[i] = text
    return HEADER + '\n'.join(rows) + '\n'


BAD_CSV = [
    ('nan', _rows((2, '0.2,1,0,nan,0.2')),
     r"d\.csv': line 4, column 'y1': the output value nan is not finite"),
    ('inf-input', _rows((1, '0.1,inf,0,0.1,0.2')),
     r"line 3, column 'u1': the input value inf is not finite"),
    ('time-back', _rows((2, '0.05,1,0,0.1,0.2')), r'line 4: time 0.05 does not increase'),
    ('step', _rows((3, '0.45,1,0,0.1,0.2')), r'line 5: time step 0.25 s is not the model dt'),
    ('text', _rows((1, '0.1,one,0,0.1,0.2')), r"line 3, column 'u1' has 'one', not a number"),
    # Python's float() reads these; a CSV reader does not (they were read as 15, -5, 12, ...)
    ('underscore', _rows((1, '0.1,1_5,0,0.1,0.2')), r"line 3, column 'u1' has '1_5', not a"),
    ('underscore-negative', _rows((2, '0.2,1,0,-0_5,0.2')),
     r"line 4, column 'y1' has '-0_5', not a number"),
    ('underscore-time', _rows((3, '0_3,1,0,0.1,0.2')), r"line 5, column 'time' has '0_3'"),
    ('arabic-digits', _rows((1, '0.1,\u0661\u0662,0,0.1,0.2')), r"column 'u1' has '\u0661\u0662'"),
    ('fullwidth-digits', _rows((1, '0.1,1,\uff15,0.1,0.2')), r"column 'u2' has '\uff15'"),
    ('hex', _rows((1, '0.1,0x10,0,0.1,0.2')), r"column 'u1' has '0x10', not a number"),
    ('two-points', _rows((1, '0.1,1.5.2,0,0.1,0.2')), r"column 'u1' has '1\.5\.2'"),
    ('empty-cell', _rows((1, '0.1,,0,0.1,0.2')), r"line 3, column 'u1' has an empty cell"),
    ('quoted-text', _rows((1, '0.1,"1_0",0,0.1,0.2')), r"column 'u1' has '1_0'"),
    ('infinity-word', _rows((1, '0.1,Infinity,0,0.1,0.2')),
     r"line 3, column 'u1': the input value inf"),
    ('short', _rows((1, '0.1,1')), r'line 3 has 2 fields'),
    ('missing-column', 'time,u1,y1,y2\n0,1,0,0\n', r"column\(s\) \['u2'\] missing"),
    ('empty', '', r'the file is empty'),
    ('header-only', HEADER, r'no data rows'),
]


@pytest.mark.parametrize('text,match', [b[1:] for b in BAD_CSV], ids=[b[0] for b in BAD_CSV])
def test_bad_csv_names_the_row(tmp_path, small_model, text, match):
    p = tmp_path / 'd.csv'
    p.write_text(text)
    with pytest.raises(DataError, match=match):
        read_csv(p, small_model)


def test_the_row_reader_takes_the_numbers_the_fast_reader_takes(tmp_path, small_model):
    """Sign, point, exponent, blanks, quotes: both readers give the same (exact) values."""
    cells = ['1', '+1', '.5', '5.', '1e-3', '-2.5E+2', ' 3 ', '\t4']
    body = [f'{0.1 * k:.1f},{c},0,0.1,0.2' for k, c in enumerate(cells)]
    fast = tmp_path / 'fast.csv'
    fast.write_text(HEADER + '\n'.join(body) + '\n')
    rows = tmp_path / 'rows.csv'    # a quoted cell: only the row reader takes the file
    rows.write_text(HEADER + '\n'.join(body).replace('0.1,0.2', '"0.1",0.2', 1) + '\n')
    want = [1, 1, 0.5, 5, 1e-3, -250, 3, 4]
    for p in (fast, rows):
        np.testing.assert_array_equal(read_csv(p, small_model).u[:, 0], want)


def test_columns_in_any_order_and_extra_columns_ignored(tmp_path, small_model):
    p = tmp_path / 'd.csv'
    p.write_text('y2,extra,time,u2,y1,u1\n' + '\n'.join(
        f'{0.2 + k},9,{0.1 * k},{k},{0.1},{1}' for k in range(4)) + '\n')
    rec = read_csv(p, small_model)
    np.testing.assert_allclose(rec.y[:, 1], [0.2, 1.2, 2.2, 3.2])
    np.testing.assert_allclose(rec.u[:, 1], [0, 1, 2, 3])


def test_round_trip_is_exact(tmp_path, small_model, small_record):
    write_record_csv(tmp_path / 'r.csv', small_model, small_record)
    back = read_csv(tmp_path / 'r.csv', small_model)
    np.testing.assert_array_equal(back.u, small_record.u)
    np.testing.assert_array_equal(back.y, small_record.y)


def test_array_shapes_named(small_model):
    with pytest.raises(ShapeError, match=r'u has shape \(3, 1\), expected \(3, 2\)'):
        make_record(small_model, [0, 0.1, 0.2], np.zeros((3, 1)), np.zeros((3, 2)))
