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
The node's append-only samples file: round trip, appends, a torn last write, reset, resume.

The file is :mod:`modelerr_ros.core.samplelog`; ``resume_samples`` picks it or the
``.samples.npz`` of ``modelerr estimate``.
"""

import os
import struct

from modelerr_ros.core.errors import EstimateError
from modelerr_ros.core.samplelog import (
    _BLOCK, _header, damaged_copy_name, log_path, MAGIC, read_log, SampleLog, scan_log,
)
from modelerr_ros.core.stream import (
    resume_samples, samples_path, save_samples, StreamingEstimator,
)
from modelerr_ros.examples.f16 import f16_model
import numpy as np
import pytest


@pytest.fixture
def live(f16_flight):
    """Two records: one from x0 with a masked stretch, one started mid-flight (warm-up)."""
    model, rec, _ = f16_flight
    se = StreamingEstimator(model)
    se.new_record('first')
    y = np.array(rec.y[:400])
    y[100:150] = np.nan                      # not learned (e.g. paused): outputs masked
    y[200, 1] = np.nan                       # one missing output
    se.ingest_chunk(rec.time[:400], rec.u[:400], y)
    se.new_record('after_gap', warmup=50)
    se.ingest_chunk(rec.time[500:800], rec.u[500:800], rec.y[500:800])
    return model, rec, se


def same(got, snap):
    assert len(got) == len(snap)
    for (rec, x0, warm), s in zip(got, snap):
        assert rec.name == s.record.name and warm == s.warmup
        # float64 written and read back bit for bit, NaN included
        np.testing.assert_array_equal(rec.time, s.record.time)
        np.testing.assert_array_equal(rec.u, s.record.u)
        np.testing.assert_array_equal(rec.y, s.record.y)
        np.testing.assert_array_equal(x0, s.x0)


def test_round_trip_then_appends_keep_the_bytes_written(tmp_path, live):
    model, rec, se = live
    path = log_path(tmp_path / 'est.json')
    assert path.name == 'est.samples.bin'
    log = SampleLog(path, model)
    log.write(se.snapshot())
    first = path.read_bytes()
    got, valid, ignored = read_log(path, model)
    same(got, se.snapshot())
    assert (valid, ignored) == (len(first), 0)
    # more samples in the open record, then a new record: appended, nothing rewritten
    se.ingest_chunk(rec.time[800:1000], rec.u[800:1000], rec.y[800:1000])
    se.new_record('third')
    se.ingest_chunk(rec.time[:120], rec.u[:120], rec.y[:120])
    added = log.write(se.snapshot())
    after = path.read_bytes()
    assert after[:len(first)] == first and len(after) == len(first) + added
    assert (log.rewrites, log.appends) == (1, 1)
    assert log.write(se.snapshot()) == 0          # nothing new: nothing written
    same(read_log(path, model)[0], se.snapshot())
    # restored from the file, the estimator holds the same samples and gives the same estimate
    back = StreamingEstimator(model)
    assert back.restore(read_log(path, model)[0]) == se.samples
    np.testing.assert_array_equal(back.estimate().tolerances, se.estimate().tolerances)


@pytest.mark.parametrize('cut', [1, 11, 200, -1], ids=['tag', 'length', 'data', 'last-byte'])
def test_a_torn_last_write_is_ignored_and_cut_off_by_the_next_append(tmp_path, live, cut):
    model, rec, se = live
    path = log_path(tmp_path / 'est.json')
    log = SampleLog(path, model)
    log.write(se.snapshot())
    before = [(r.name, r.N) for r, *_ in read_log(path, model)[0]]
    size0 = path.stat().st_size
    se.ingest_chunk(rec.time[800:900], rec.u[800:900], rec.y[800:900])
    log.write(se.snapshot())
    size1 = path.stat().st_size
    # the crash: the second write only partly on disk
    keep = size0 + cut if cut > 0 else size1 + cut
    with open(path, 'r+b') as fh:
        fh.truncate(keep)
    got, valid, ignored = read_log(path, model)
    assert [(r.name, r.N) for r, *_ in got] == before
    assert (valid, ignored) == (size0, keep - size0)
    # a restarted node resumes the whole writes and appends after them
    back = StreamingEstimator(model)
    back.restore(got)
    again = SampleLog(path, model)
    again.adopt(back.snapshot(), valid)
    back.new_record('later')
    back.ingest_chunk(rec.time[:60], rec.u[:60], rec.y[:60])
    again.write(back.snapshot())
    assert again.rewrites == 0
    got2, _, ignored2 = read_log(path, model)
    assert ignored2 == 0
    same(got2, back.snapshot())


def test_a_damaged_byte_in_the_last_block_is_ignored(tmp_path, live):
    model, rec, se = live
    path = log_path(tmp_path / 'est.json')
    log = SampleLog(path, model)
    log.write(se.snapshot())
    size0 = path.stat().st_size
    se.ingest_chunk(rec.time[800:900], rec.u[800:900], rec.y[800:900])
    log.write(se.snapshot())
    raw = bytearray(path.read_bytes())
    raw[size0 + 40] ^= 0xFF                   # inside the second write's payload
    path.write_bytes(bytes(raw))
    got, valid, ignored = read_log(path, model)
    assert valid == size0 and ignored == len(raw) - size0
    assert sum(r.N for r, *_ in got) == se.samples - 100


def test_after_a_reset_the_file_is_rewritten_with_the_new_samples_only(tmp_path, live):
    model, rec, se = live
    path = log_path(tmp_path / 'est.json')
    log = SampleLog(path, model)
    log.write(se.snapshot())
    se.reset()
    se.new_record('fresh')
    se.ingest_chunk(rec.time[:80], rec.u[:80], rec.y[:80])
    log.write(se.snapshot())
    assert log.rewrites == 2
    same(read_log(path, model)[0], se.snapshot())


def test_resume_takes_the_log_unless_an_offline_npz_is_newer(tmp_path, live):
    model, rec, se = live
    est = tmp_path / 'est.json'
    assert resume_samples(est, model) is None
    # modelerr estimate's samples file (the .npz) alone: read, for a node started from it
    save_samples(samples_path(est), se.snapshot()[:1], model)
    got = resume_samples(est, model)
    assert got.path == samples_path(est) and got.valid is None
    same(got.records, se.snapshot()[:1])
    # the node's log written after it: the log
    SampleLog(log_path(est), model).write(se.snapshot())
    got = resume_samples(est, model)
    assert got.path == log_path(est)
    same(got.records, se.snapshot())
    # an offline estimate written over the node's files later: its .npz
    t = log_path(est).stat().st_mtime_ns
    os.utime(samples_path(est), ns=(t + 10**9, t + 10**9))
    assert resume_samples(est, model).path == samples_path(est)


@pytest.mark.parametrize('content,match', [
    (b'', 'not a modelerr samples log'),
    (b'PK\x03\x04 a zip', 'not a modelerr samples log'),
], ids=['empty', 'another-format'])
def test_not_a_samples_log(tmp_path, content, match):
    path = tmp_path / 'x.samples.bin'
    path.write_bytes(content)
    with pytest.raises(EstimateError, match=match):
        read_log(path, f16_model())


def test_a_log_of_another_model_is_refused(tmp_path, live, small_model):
    model, _, se = live
    path = tmp_path / 'x.samples.bin'
    SampleLog(path, model).write(se.snapshot())
    with pytest.raises(EstimateError, match="is for model 'f16_longitudinal'"):
        read_log(path, small_model)


@pytest.fixture
def five_blocks(tmp_path, live):
    """
    Write a log of five blocks in four writes; return it and where each block starts.

    B0: 'first' [0, 400); B1: 'after_gap' [0, 300); B2: 'after_gap' [300, 500);
    B3: 'third' [0, 120); B4: 'third' [120, 220).
    """
    model, rec, se = live
    path = log_path(tmp_path / 'est.json')
    log = SampleLog(path, model)
    starts = [len(_header(model))]
    log.write(se.snapshot())
    starts.append(starts[0] + _BLOCK.size + struct.unpack_from(
        '<I', path.read_bytes(), starts[0] + 4)[0])
    se.ingest_chunk(rec.time[800:1000], rec.u[800:1000], rec.y[800:1000])
    starts.append(path.stat().st_size)
    log.write(se.snapshot())
    se.new_record('third')
    se.ingest_chunk(rec.time[:120], rec.u[:120], rec.y[:120])
    starts.append(path.stat().st_size)
    log.write(se.snapshot())
    se.ingest_chunk(rec.time[120:220], rec.u[120:220], rec.y[120:220])
    starts.append(path.stat().st_size)
    log.write(se.snapshot())
    assert log.rewrites == 1 and log.appends == 3
    return model, se, path, starts


# (where the byte is flipped, the samples that survive: (record, first, end) of the originals,
#  samples known lost, whether the file may be appended to)
FLIPS = [
    (('magic', 3), [(0, 0, 400), (1, 0, 500), (2, 0, 220)], 0, False),
    (('meta', 10), [(0, 0, 400), (1, 0, 500), (2, 0, 220)], 0, False),
    (('B0', 40), [(1, 0, 500), (2, 0, 220)], 0, False),
    (('B1', 1), [(0, 0, 400), (1, 300, 500), (2, 0, 220)], 300, False),
    (('B1', 5), [(0, 0, 400), (1, 300, 500), (2, 0, 220)], 300, False),
    (('B1', 200), [(0, 0, 400), (1, 300, 500), (2, 0, 220)], 300, False),
    (('B2', 60), [(0, 0, 400), (1, 0, 300), (2, 0, 220)], 0, False),
    (('B3', 30), [(0, 0, 400), (1, 0, 500), (2, 120, 220)], 120, False),
    (('B4', 300), [(0, 0, 400), (1, 0, 500), (2, 0, 120)], 0, False),
    # the last block's length made larger than the file: a whole block, not a write cut
    # short (its CRC matches the bytes there are), so the file is kept, never cut
    (('B4', 6), [(0, 0, 400), (1, 0, 500), (2, 0, 120)], 0, False),
]


@pytest.mark.parametrize('where,survive,known,appendable', FLIPS,
                         ids=['magic', 'header-json', 'first-block', 'block-tag',
                              'block-length', 'block-data', 'middle-block', 'record-start',
                              'last-block', 'last-block-length'])
def test_a_damaged_byte_loses_its_block_only(five_blocks, where, survive, known, appendable):
    model, se, path, starts = five_blocks
    snap = se.snapshot()
    raw = bytearray(path.read_bytes())
    part, at = where
    off = at if part in ('magic', 'meta') else starts[int(part[1])] + at
    if part == 'meta':
        off += len(MAGIC) + 8
    raw[off] ^= 0x5A
    path.write_bytes(bytes(raw))
    scan = scan_log(path, model)
    assert scan.appendable == appendable and scan.samples_lost == known
    assert len(scan.lost) == 1 and scan.ignored > 0
    assert len(scan.records) == len(survive)
    for (rec, x0, warm), (k, a, b) in zip(scan.records, survive):
        src = snap[k].record
        np.testing.assert_array_equal(rec.time, src.time[a:b])
        np.testing.assert_array_equal(rec.u, src.u[a:b])
        np.testing.assert_array_equal(rec.y, src.y[a:b])
        if a == 0:      # a record from its start keeps its initial state and warm-up
            assert rec.name == src.name and warm == snap[k].warmup
            np.testing.assert_array_equal(x0, snap[k].x0)
        else:           # after a lost block: a record of its own, started mid-flight
            assert rec.name == f'{src.name}@{a}' and warm > 0 and np.all(np.isfinite(x0))
    note = scan.describe(path)
    assert note.startswith(f"samples file '{path}': skipped ") and 'resumed' in note
    assert f'{known} samples known lost' in note
    # a block no later block of its record follows: its size in samples is not known
    assert ('no later block tells' in note) == (part in ('B0', 'B2', 'B4'))


def test_a_damaged_file_is_kept_aside_never_cut_and_the_next_write_holds_every_sample(
        five_blocks, live):
    model, se, path, starts = five_blocks
    _, rec, _ = live
    raw = bytearray(path.read_bytes())
    raw[starts[1] + 100] ^= 0x01                 # 'after_gap' loses its first 300 samples
    path.write_bytes(bytes(raw))
    got = resume_samples(path.with_name('est.json'), model)
    assert not got.appendable and '300 samples known lost' in got.note
    back = StreamingEstimator(model)
    assert back.restore(got.records) == se.samples - 300
    log = SampleLog(path, model)
    log.adopt(back.snapshot(), got.valid, got.appendable)
    assert path.read_bytes() == bytes(raw)       # nothing changes before the next write
    back.new_record('later')
    back.ingest_chunk(rec.time[:60], rec.u[:60], rec.y[:60])
    log.write(back.snapshot())
    assert log.rewrites == 1 and log.kept == path.with_name('est.samples.bin.damaged')
    assert log.kept.read_bytes() == bytes(raw)   # the damaged file as it was, kept whole
    again = scan_log(path, model)
    assert again.lost == () and again.appendable
    same(again.records, back.snapshot())
    # a second damaged file later is kept beside the first, not over it
    assert damaged_copy_name(path).name == 'est.samples.bin.damaged.2'


@pytest.mark.parametrize('cut', [3, 10, 500], ids=['in-tag', 'in-length', 'in-data'])
def test_a_truncated_tail_is_a_write_cut_short(five_blocks, cut):
    model, se, path, starts = five_blocks
    with open(path, 'r+b') as fh:
        fh.truncate(starts[4] + cut)
    scan = scan_log(path, model)
    assert scan.appendable and [lo.what for lo in scan.lost] == ['torn']
    assert (scan.valid, scan.ignored) == (starts[4], cut)
    assert [r.N for r, *_ in scan.records] == [400, 500, 120]


def test_a_flipped_byte_in_an_npz_samples_file_is_one_refusal_never_a_crash(tmp_path, live):
    """
    A .samples.npz (the CLI's) with one flipped bit in its structure.

    Every byte of each array's .npy header and of the zip's central directory at the end,
    flipped: each read gives the samples (the flip fell where nothing is read) or the one
    EstimateError the estimator's resume turns into a line; never tokenize's TokenError,
    RuntimeError ('encrypted'), NotImplementedError or KeyError from inside numpy's reader.
    """
    from modelerr_ros.core.stream import load_samples

    model, rec, se = live
    good = tmp_path / 'e.samples.npz'
    save_samples(good, [(s.record, s.x0, s.warmup) for s in se.snapshot()], model)
    raw = good.read_bytes()
    heads = [i for i in range(len(raw)) if raw.startswith(b'\x93NUMPY', i)]
    assert heads                     # stored arrays: their headers are in the file as written
    where = sorted({*(j for i in heads for j in range(i, min(i + 128, len(raw)))),
                    *range(max(0, len(raw) - 600), len(raw))})
    bad = tmp_path / 'x.samples.npz'
    refused = 0
    for at in where:
        data = bytearray(raw)
        data[at] ^= 1
        bad.write_bytes(bytes(data))
        try:
            load_samples(bad, model)
        except EstimateError as exc:
            assert "samples file '" in str(exc) and 'delete it' in str(exc), exc
            refused += 1
    assert refused > len(where) // 4, (refused, len(where))
