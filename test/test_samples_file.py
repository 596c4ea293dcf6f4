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

from modelerr_ros.core.errors import EstimateError
from modelerr_ros.core.samplelog import log_path, read_log, SampleLog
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
