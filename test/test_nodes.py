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
The estimator and RMI nodes as separate processes over real DDS (issue 3 tests 1, 3, 4).

A player process (``modelerr publish``) plays F-16 flights from ``modelerr simulate`` on the
shipped topics (JointState surfaces, QuaternionStamped attitude, Imu, Vector3Stamped air data),
stamped, 50x faster than real time. Results are compared with the CLI on the same samples.
"""

import csv
import json

import numpy as np
import pytest

from ros_helpers import (CONFIG, domain_id, EST_CFG, modelerr, node_listener, play, Proc, RMI_CFG,
                         SHIPPED_EST_CFG, SHIPPED_RMI_CFG, start_node)

FLIGHT_S = 150.0
ONSET = 75.0
N = int(FLIGHT_S / 0.2) + 1
MODEL = str(CONFIG / 'f16_longitudinal.yaml')


@pytest.fixture(scope='module')
def domain():
    return domain_id()


@pytest.fixture(scope='module')
def listener(domain):
    lis = node_listener(domain, 'estimate', 'tolerances', 'alarm', 'intervals')
    yield lis
    lis.close()


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp('flights')
    for name, extra in (('a', []), ('d', ['--damage', f'M_de=0.6@{ONSET}']),
                        ('b', []), ('c', [])):
        seed = {'a': '21', 'd': '21', 'b': '22', 'c': '23'}[name]
        modelerr('simulate', 'f16', '-o', str(d / f'{name}.csv'), '--duration', str(FLIGHT_S),
                 '--seed', seed, *extra, cwd=d)
    return d


def read_monitor_csv(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    head, data = rows[0], np.array(rows[1:], dtype=float)
    return {h: data[:, i] for i, h in enumerate(head)}


def intervals_between(listener, start_ns, end_ns):
    from msg_adapters.encode import decode_intervals
    from msg_adapters.fields import stamp_ns

    got = {}
    for m in listener.get('/modelerr/intervals'):
        st = stamp_ns(m)
        if start_ns <= st <= end_ns:
            got[st] = decode_intervals(m)
    return [got[k] for k in sorted(got)], sorted(got)


def ingested(listener, node='estimator'):
    st = listener.status(node)
    return int(st['samples_ingested']) if st else -1


def start_nodes(tmp_path, tag, domain, estimator=None, rmi=None, cfg=(EST_CFG, RMI_CFG)):
    """
    Start the estimator (and RMI node, when ``rmi`` is a dict) with the shipped F-16 config.

    Open loop unless ``cfg`` is the shipped files as they are; plus this test's overrides;
    defaults: no periodic solve, status every 0.1 s, no alarm pause.
    """
    # gap_start model: the flights played one after another each start at trim, as the CLI's
    # records (each from x0) that the node's results are compared with
    base = {'solve_period_s': 1000.0, 'diagnostics_period_s': 0.1, 'pause_on_alarm': 'false',
            'gap_start': 'model'}
    text = 'estimator:\n  ros__parameters:\n' + ''.join(
        f'    {k}: {v}\n' for k, v in {**base, **(estimator or {})}.items())
    if rmi is not None:
        text += 'rmi_monitor:\n  ros__parameters:\n' + ''.join(
            f'    {k}: {v}\n'
            for k, v in {'diagnostics_period_s': 0.1, 'gap_start': 'model', **rmi}.items())
    params = tmp_path / f'{tag}_params.yaml'
    params.write_text(text)
    est = start_node('estimator', tmp_path, f'estimator_{tag}', domain,
                     [*cfg[0], params])
    if rmi is None:
        return est
    return est, start_node('rmi_monitor', tmp_path, f'rmi_{tag}', domain,
                           [*cfg[1], params])


def solve_and_match_cli(listener, tmp_path, csvs, name, extra=(), model=MODEL):
    """
    Call solve_now and wait for the new estimate; return the node's estimate.

    It must equal `modelerr estimate` on ``csvs`` (same samples, same code: rtol 1e-6 as the
    issue asks).
    """
    from msg_adapters.encode import decode_estimate
    n0 = len(listener.get('/modelerr/estimate'))
    resp = listener.call_trigger('/estimator/solve_now')
    assert resp.success, resp.message
    listener.wait_for(lambda: len(listener.get('/modelerr/estimate')) > n0, 30, 'new estimate')
    node_est = decode_estimate(listener.get('/modelerr/estimate')[-1])
    out = tmp_path / f'{name}.json'
    modelerr('estimate', model, *map(str, csvs), '-o', str(out), *extra, cwd=tmp_path)
    ref = json.loads(out.read_text())
    np.testing.assert_allclose(node_est.tolerances, [p['tolerance'] for p in ref['parameters']],
                               rtol=1e-6, atol=1e-12)
    return node_est


def test_end_to_end_estimator_rmi_and_cli_agree(tmp_path, flights, domain, listener):
    est_file = tmp_path / 'node_estimate.json'
    est, rmi = start_nodes(tmp_path, 'e2e', domain,
                           {'estimate_file': est_file, 'pause_on_alarm': 'true',
                            'alarm_hold_s': 1000.0}, {})
    try:
        # 1. learn from flight a; solve on demand
        play(tmp_path, flights / 'a.csv', domain, start=1000.0)
        listener.wait_for(lambda: ingested(listener) == N, 30, f'{N} samples ingested')
        resp = listener.call_trigger('/estimator/solve_now')
        assert resp.success, resp.message
        listener.wait_for(lambda: listener.get('/modelerr/tolerances'), 30, 'tolerances')
        from msg_adapters.encode import decode_estimate, decode_tolerances
        published = decode_tolerances(listener.get('/modelerr/tolerances')[-1])
        node_est = decode_estimate(listener.get('/modelerr/estimate')[-1])
        modelerr('estimate', MODEL, str(flights / 'a.csv'), '-o', str(tmp_path / 'cli.json'),
                 cwd=tmp_path)
        cli = json.loads((tmp_path / 'cli.json').read_text())
        cli_tol = np.array([p['tolerance'] for p in cli['parameters']])
        cli_corr = np.array([p['correction'] for p in cli['parameters']])
        node_tol = np.array([published[p['name']][2] for p in cli['parameters']])
        node_corr = np.array([published[p['name']][1] for p in cli['parameters']])
        # same samples, same code: only float rounding differs (issue: rtol 1e-6)
        np.testing.assert_allclose(node_tol, cli_tol, rtol=1e-6, atol=1e-12)
        np.testing.assert_allclose(node_corr, cli_corr, rtol=1e-6, atol=1e-12)
        assert node_est.coverage.samples == N
        listener.wait_for(est_file.exists, 10, 'estimate file')

        # 2. the RMI node switched to the estimate; replay flight a as a healthy flight
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get(
            'estimate_switches') == '1', 20, 'RMI took the estimate')
        play(tmp_path, flights / 'a.csv', domain, start=2000.0)
        # 3. the damaged flight: the same flight with 40 % elevator loss from ONSET
        play(tmp_path, flights / 'd.csv', domain, start=3000.0)
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get('samples')
                          == str(3 * N), 30, 'RMI saw every sample')
        for name, start in (('a', 2000.0), ('d', 3000.0)):
            out = tmp_path / f'monitor_{name}.csv'
            modelerr('monitor', MODEL, str(est_file), str(flights / f'{name}.csv'), '-o',
                     str(out), cwd=tmp_path)
            ref = read_monitor_csv(out)
            ivs, stamps = intervals_between(listener, int(start * 1e9),
                                            int((start + FLIGHT_S) * 1e9))
            assert len(ivs) == N, f'flight {name}: {len(ivs)} intervals received of {N}'
            np.testing.assert_array_equal(np.diff(stamps), 200_000_000)
            for o, out_name in enumerate(['theta', 'q', 'alpha']):
                for field, col in (('lower', '_lower'), ('upper', '_upper'),
                                   ('nominal', '_nominal'), ('measured', '')):
                    got = np.array([iv[field][o] for iv in ivs])
                    # CSV holds 17 significant digits; the live path reorders a few sums
                    np.testing.assert_allclose(got, ref[out_name + col], rtol=1e-9,
                                               atol=1e-13, err_msg=f'{name} {out_name} {field}')
        # the alarm: never on the healthy replay, raised after the onset on the damaged flight
        from modelerr_ros.core.rmi import alarm_rule, is_outside
        alarm_times = []
        for name, start in (('a', 2000.0), ('d', 3000.0)):
            ivs, stamps = intervals_between(listener, int(start * 1e9),
                                            int((start + FLIGHT_S) * 1e9))
            y = np.array([iv['measured'] for iv in ivs])
            nom = np.array([iv['nominal'] for iv in ivs])
            half = np.array([iv['upper'] for iv in ivs]) - nom
            alarm = alarm_rule(is_outside(y, nom, half), 3)
            alarm_times.append(np.array(stamps)[alarm] * 1e-9 - start)
        assert alarm_times[0].size == 0, 'false alarm on the healthy flight'
        assert alarm_times[1].size > 0, 'damage not detected'
        assert alarm_times[1][0] > ONSET
        rmi_status = listener.status('rmi_monitor')
        assert int(rmi_status['alarm_episodes']) >= 1
        from diagnostic_msgs.msg import DiagnosticStatus
        levels = {st.level for m in listener.get('/diagnostics') for st in m.status
                  if st.name.startswith('rmi_monitor:')}
        assert DiagnosticStatus.ERROR in levels and DiagnosticStatus.OK in levels
        # the estimator paused learning on the RMI alarm and said so
        paused = [s for s in listener.statuses('estimator') if 'RMI alarm' in s.get('paused', '')]
        assert paused, 'estimator never reported the alarm pause'
        assert int(listener.status('estimator')['samples_learned']) < 3 * N
    finally:
        est.stop()
        rmi.stop()
    assert 'Traceback' not in est.log() + rmi.log(), est.log() + rmi.log()


def test_restart_resumes_without_losing_learned_rows(tmp_path, flights, domain, listener):
    est_file = tmp_path / 'resume.json'
    proc = start_nodes(tmp_path, 'resume1', domain, {'estimate_file': est_file})
    try:
        n0 = len(listener.get('/modelerr/estimate'))
        play(tmp_path, flights / 'b.csv', domain, start=5000.0, wait=1)
        listener.wait_for(lambda: ingested(listener) == N, 30, 'flight b ingested')
        assert listener.call_trigger('/estimator/solve_now').success
        listener.wait_for(lambda: len(listener.get('/modelerr/estimate')) > n0, 30, 'estimate')
        listener.wait_for(est_file.exists, 10, 'estimate file')
        written = json.loads(est_file.read_text())
        from modelerr_ros.core.samplelog import log_path, read_log
        first_write = log_path(est_file).read_bytes()   # written before the estimate file
        # more data after the last write, then a hard kill (no shutdown handler runs)
        play(tmp_path, flights / 'c.csv', domain, start=6000.0, wait=1)
    finally:
        proc.kill()
    listener.msgs['/diagnostics'].clear()
    n1 = len(listener.get('/modelerr/estimate'))
    proc = start_nodes(tmp_path, 'resume2', domain,
                       {'estimate_file': est_file, 'resume': 'true'})
    try:
        # the restarted node publishes the saved estimate at once and holds its rows
        listener.wait_for(lambda: len(listener.get('/modelerr/estimate')) > n1, 30,
                          'resumed estimate')
        from msg_adapters.encode import decode_estimate
        resumed = decode_estimate(listener.get('/modelerr/estimate')[-1])
        np.testing.assert_array_equal(resumed.tolerances,
                                      [p['tolerance'] for p in written['parameters']])
        listener.wait_for(lambda: ingested(listener) == N, 30, 'restored rows')
        play(tmp_path, flights / 'c.csv', domain, start=7000.0, wait=1)
        listener.wait_for(lambda: ingested(listener) == 2 * N, 30, 'flight c ingested')
        after = solve_and_match_cli(listener, tmp_path, [flights / 'b.csv', flights / 'c.csv'],
                                    'bc')
        assert [r.samples for r in after.records] == [N, N]
    finally:
        proc.stop()
    # the samples file was appended to, never rewritten: the first write is its beginning
    final = log_path(est_file).read_bytes()
    assert len(final) > len(first_write) and final.startswith(first_write)
    from modelerr_ros.examples.f16 import f16_model
    recs, _, ignored = read_log(log_path(est_file), f16_model())
    assert [r.N for r, *_ in recs] == [N, N] and ignored == 0


def test_a_damaged_samples_file_costs_one_block_and_is_kept_aside(tmp_path, flights, domain,
                                                                  listener):
    """
    Resume from a samples file with a damaged middle block: only that flight is lost.

    The node resumes the flights before and after it, says what was lost, learns the same
    estimate as the CLI on those flights, and at its first write keeps the damaged file whole
    beside the new one.
    """
    import struct

    from modelerr_ros.core.records import read_csv
    from modelerr_ros.core.samplelog import _header, log_path, SampleLog, scan_log
    from modelerr_ros.core.stream import StreamingEstimator
    from modelerr_ros.examples.f16 import f16_model
    model = f16_model()
    se = StreamingEstimator(model)
    for name in 'abc':
        rec = read_csv(flights / f'{name}.csv', model)
        se.new_record(name, warmup=0)
        se.ingest_chunk(rec.time, rec.u, rec.y)
    est_file = tmp_path / 'damaged.json'
    path = log_path(est_file)
    SampleLog(path, model).write(se.snapshot())      # the header, then one block per flight
    raw = bytearray(path.read_bytes())
    second = len(_header(model))
    second += 12 + struct.unpack_from('<I', raw, second + 4)[0]
    raw[second + 500] ^= 0x04                        # a flipped bit in flight b's block
    path.write_bytes(bytes(raw))
    listener.msgs['/diagnostics'].clear()            # no status of an earlier test's node
    proc = start_nodes(tmp_path, 'damaged', domain, {'estimate_file': est_file,
                                                     'resume': 'true'})
    try:
        listener.wait_for(lambda: ingested(listener) == 2 * N, 30, 'flights a and c restored')
        assert 'skipped a damaged block' in proc.log(), proc.log()
        assert f'{2 * N} samples of intact blocks resumed' in proc.log()
        assert path.read_bytes() == bytes(raw)       # untouched until the next write
        after = solve_and_match_cli(listener, tmp_path, [flights / 'a.csv', flights / 'c.csv'],
                                    'ac')
        assert [r.samples for r in after.records] == [N, N]
        listener.wait_for(lambda: path.with_name(path.name + '.damaged').exists(), 10,
                          'damaged file kept aside')
    finally:
        proc.stop()
    assert path.with_name(path.name + '.damaged').read_bytes() == bytes(raw)
    scan = scan_log(path, model)
    assert scan.lost == () and [r.N for r, *_ in scan.records] == [N, N]
    assert 'Traceback' not in proc.log(), proc.log()


def test_ingest_continues_while_a_large_solve_runs(tmp_path, flights, domain, listener):
    """Keep samples flowing during the solve of a deliberately large accumulated set (restored)."""
    from modelerr_ros.core.records import read_csv
    from modelerr_ros.core.stream import samples_path, save_samples
    from modelerr_ros.examples.f16 import f16_model
    model = f16_model()
    rec = read_csv(flights / 'b.csv', model)
    # 640 records x 751 samples = 480k samples, 1.4M rows: a solve long enough (about a second
    # on the 2-core VM with the compiled kernel) for hundreds of samples to arrive during it
    copies = 640
    from dataclasses import replace
    est_file = tmp_path / 'big.json'
    modelerr('estimate', MODEL, str(flights / 'b.csv'), '-o', str(est_file), cwd=tmp_path)
    save_samples(samples_path(est_file),
                 [(replace(rec, name=f'r{k}'), None) for k in range(copies)], model)
    # resume from big.json and its 120k samples
    proc = start_nodes(tmp_path, 'big', domain,
                       {'estimate_file': est_file, 'resume': 'true', 'diagnostics_period_s': 0.05})
    try:
        base = copies * N
        listener.wait_for(lambda: ingested(listener) == base, 60, 'restored rows')
        # the flight plays for 15 s (50x); the solve is requested once samples are flowing
        player = Proc(['-m', 'modelerr_ros.cli', 'publish', str(flights / 'c.csv'), '--signals',
                       str(CONFIG / 'signals.yaml'), '--rate', '50', '--start', '9000',
                       '--wait', '1', '--quiet'], tmp_path / 'play_big.log', domain)
        try:
            listener.wait_for(lambda: ingested(listener) > base + 20, 60, 'samples flowing')
            listener.msgs['/diagnostics'].clear()
            assert listener.call_trigger('/estimator/solve_now').success
            listener.wait_for(lambda: (listener.status('estimator') or {}).get('solving')
                              == 'True', 10, 'solve started')
            assert player.wait(120) == 0, player.log()
        finally:
            player.stop()
        listener.wait_for(lambda: ingested(listener) == base + N, 30, 'every sample')
        listener.wait_for(lambda: (listener.status('estimator') or {}).get('solving')
                          == 'False', 120, 'solve finished')
        during = [int(s['samples_ingested']) for s in listener.statuses('estimator')
                  if s['solving'] == 'True']
        # several status messages during the solve, with the count growing between them
        assert len(during) >= 3
        assert max(during) - min(during) > 100, during
        final = listener.status('estimator')
        assert int(final['rejected_late']) == 0
        assert int(final['rejected_out_of_order']) == 0
    finally:
        proc.stop()


def test_started_from_an_offline_estimate_keeps_earlier_flights(
        tmp_path, flights, domain, listener):
    """
    Start from `modelerr estimate` over earlier flights and learn on without forgetting them.

    The node learns on in adaptive mode and keeps the offline estimate's calibrated margin.
    """
    est_file = tmp_path / 'offline.json'
    modelerr('estimate', MODEL, str(flights / 'a.csv'), str(flights / 'b.csv'), '-o',
             str(est_file), '--cross-validate', '2', cwd=tmp_path)
    margin = json.loads(est_file.read_text())['margin']
    assert margin > 1.0   # so that keeping it is tested
    proc = start_nodes(tmp_path, 'offline', domain, {'estimate_file': est_file, 'resume': 'true'})
    try:
        listener.msgs['/diagnostics'].clear()
        listener.wait_for(lambda: ingested(listener) == 2 * N, 30, 'earlier flights restored')
        play(tmp_path, flights / 'c.csv', domain, start=8000.0, wait=1)
        listener.wait_for(lambda: ingested(listener) == 3 * N, 30, 'flight c ingested')
        after = solve_and_match_cli(listener, tmp_path, [flights / f'{x}.csv' for x in 'abc'],
                                    'abc')
        assert [r.samples for r in after.records] == [N, N, N]
        # a margin cannot be re-measured live: the resumed estimate's is kept
        assert after.margin == pytest.approx(margin, rel=1e-12)
    finally:
        proc.stop()


def test_mid_flight_start_fits_the_initial_state(tmp_path, flights, domain, listener):
    """
    Start the nodes mid-flight (record_start: estimate) and fit the initial state.

    A cut of a flight gives a feasible estimate equal to `modelerr estimate --start-state
    estimate`, and RMI intervals equal to `modelerr monitor --start-state estimate` (no
    intervals during the warm-up).
    """
    from modelerr_ros.core.records import read_csv, write_record_csv
    from modelerr_ros.examples.f16 import f16_model
    from dataclasses import replace
    model = f16_model()
    full = read_csv(flights / 'a.csv', model)
    cut = replace(full, time=full.time[300:] - full.time[300], u=full.u[300:], y=full.y[300:])
    cut_csv = tmp_path / 'cut.csv'
    write_record_csv(cut_csv, model, cut)
    est_file = tmp_path / 'mid.json'
    warm = {'record_start': 'estimate', 'warmup_s': 20.0}
    est, rmi = start_nodes(tmp_path, 'mid', domain, {'estimate_file': est_file, **warm}, warm)
    try:
        listener.msgs['/diagnostics'].clear()
        play(tmp_path, cut_csv, domain, start=11000.0)
        listener.wait_for(lambda: ingested(listener) == cut.N, 30, 'cut ingested')
        node_est = solve_and_match_cli(listener, tmp_path, [cut_csv], 'cli_mid',
                                       ('--start-state', 'estimate', '--warmup', '20'))
        listener.wait_for(est_file.exists, 10, 'estimate file')
        assert node_est.coverage.outside == 0
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get(
            'estimate_switches') == '1', 20, 'RMI took the estimate')
        play(tmp_path, cut_csv, domain, start=12000.0)
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get('samples')
                          == str(2 * cut.N), 30, 'RMI saw every sample')
        out = tmp_path / 'monitor_mid.csv'
        modelerr('monitor', MODEL, str(est_file), str(cut_csv), '-o', str(out),
                 '--start-state', 'estimate', '--warmup', '20', cwd=tmp_path)
        ref_iv = read_monitor_csv(out)
        W = 100
        ivs, stamps = intervals_between(listener, int(12000e9), int((12000 + 1000) * 1e9))
        assert len(ivs) == cut.N - W
        for o, name in enumerate(['theta', 'q', 'alpha']):
            got = np.array([iv['upper'][o] for iv in ivs])
            # monitor writes no rows for the warm-up either (as the node publishes none)
            np.testing.assert_allclose(got, ref_iv[name + '_upper'], rtol=1e-9, atol=1e-13)
        assert ref_iv['alarm'].sum() == 0
    finally:
        est.stop()
        rmi.stop()
    assert 'Traceback' not in est.log() + rmi.log()


def test_rmi_switches_estimate_mid_record_without_spurious_alarm(tmp_path, flights, domain,
                                                                 listener):
    """
    Switch to a new estimate in the middle of a monitored record without a spurious alarm.

    The RMI node re-runs the record with it, so every interval equals `modelerr monitor` with
    the estimate in force at that sample (the old one up to the switch, the new one from it
    on). A node that restarted its filter at the switch would differ from there on (and raise
    a spurious alarm).
    """
    est, rmi = start_nodes(tmp_path, 'sw', domain, {}, {})
    from msg_adapters.encode import decode_estimate
    try:
        listener.msgs['/diagnostics'].clear()
        play(tmp_path, flights / 'b.csv', domain, start=14000.0)
        listener.wait_for(lambda: ingested(listener) == N, 30, 'flight b ingested')
        n0 = len(listener.get('/modelerr/estimate'))
        assert listener.call_trigger('/estimator/solve_now').success
        listener.wait_for(lambda: len(listener.get('/modelerr/estimate')) > n0, 30, 'estimate 1')
        est1 = decode_estimate(listener.get('/modelerr/estimate')[-1])
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get(
            'estimate_switches') == '1', 20, 'RMI took estimate 1')
        # flight a, slowly enough to solve in the middle of it
        player = Proc(['-m', 'modelerr_ros.cli', 'publish', str(flights / 'a.csv'),
                       '--signals', str(CONFIG / 'signals.yaml'), '--rate', '25', '--start',
                       '15000', '--wait', '2', '--quiet'], tmp_path / 'play_sw.log', domain)
        try:
            listener.wait_for(lambda: ingested(listener) > N + N // 3, 60, 'flight a under way')
            n1 = len(listener.get('/modelerr/estimate'))
            assert listener.call_trigger('/estimator/solve_now').success
            listener.wait_for(lambda: len(listener.get('/modelerr/estimate')) > n1, 30,
                              'estimate 2')
            assert player.wait(120) == 0, player.log()
        finally:
            player.stop()
        est2 = decode_estimate(listener.get('/modelerr/estimate')[-1])
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get('samples')
                          == str(2 * N), 30, 'RMI saw every sample')
        assert (listener.status('rmi_monitor') or {}).get('estimate_switches') == '2'
    finally:
        est.stop()
        rmi.stop()
    assert not np.allclose(est1.tolerances, est2.tolerances)
    refs = []
    for k, e in enumerate((est1, est2)):
        e.save(tmp_path / f'e{k}.json')
        out = tmp_path / f'mon{k}.csv'
        modelerr('monitor', MODEL, str(tmp_path / f'e{k}.json'), str(flights / 'a.csv'), '-o',
                 str(out), cwd=tmp_path)
        refs.append(read_monitor_csv(out))
    ivs, _ = intervals_between(listener, int(15000e9), int((15000 + FLIGHT_S) * 1e9))
    assert len(ivs) == N
    names = ('theta', 'q', 'alpha')

    def same(p, ref):
        return np.allclose(ivs[p]['upper'], [ref[n + '_upper'][p] for n in names],
                           rtol=1e-9, atol=1e-13)
    old = [same(p, refs[0]) for p in range(N)]
    new = [same(p, refs[1]) for p in range(N)]
    switch = old.index(False)
    assert 10 < switch < N - 10, switch
    assert all(old[:switch]) and all(new[switch:])


def test_infeasible_solve_is_reported_and_keeps_the_data(tmp_path, flights, domain, listener):
    """
    Report an infeasible solve and keep the data.

    A record cut mid-flight, started from trim (record_start: model): no tolerance can explain
    its first samples. The solve fails with the LP's message on /diagnostics (ERROR), the node
    keeps running and keeps every sample.
    """
    from modelerr_ros.core.records import read_csv, write_record_csv
    from modelerr_ros.examples.f16 import f16_model
    from dataclasses import replace
    model = f16_model()
    full = read_csv(flights / 'c.csv', model)
    cut = replace(full, time=full.time[400:] - full.time[400], u=full.u[400:], y=full.y[400:])
    cut_csv = tmp_path / 'cut.csv'
    write_record_csv(cut_csv, model, cut)
    proc = start_nodes(tmp_path, 'bad', domain)
    try:
        listener.msgs['/diagnostics'].clear()
        play(tmp_path, cut_csv, domain, start=16000.0, wait=1)
        listener.wait_for(lambda: ingested(listener) == cut.N, 30, 'cut ingested')
        assert listener.call_trigger('/estimator/solve_now').success
        from diagnostic_msgs.msg import DiagnosticStatus

        def failed():
            for m in reversed(listener.get('/diagnostics')):
                for st in m.status:
                    if st.name.startswith('estimator:') and st.level == DiagnosticStatus.ERROR:
                        return {kv.key: kv.value for kv in st.values}
            return None
        st = listener.wait_for(failed, 30, 'ERROR status')
        assert 'infeasible' in st['last_error'] or 'unstable' in st['last_error']
        assert int(st['samples_ingested']) == cut.N
        assert proc.p.poll() is None, 'the node ended'
    finally:
        proc.stop()
    assert 'Traceback' not in proc.log()


def test_freeze_and_reset_services(tmp_path, flights, domain, listener):
    """
    Stop learning with ~/freeze and forget with ~/reset.

    While frozen, samples still advance the state but add no rows. The samples file written
    before the reset is kept beside the new one, never written over.
    """
    est_file = tmp_path / 'svc.json'
    proc = start_nodes(tmp_path, 'svc', domain, {'estimate_file': est_file})
    try:
        listener.msgs['/diagnostics'].clear()
        resp = listener.call_trigger('/estimator/freeze', data=True)
        assert resp.success and 'frozen' in resp.message
        listener.wait_for(lambda: (listener.status('estimator') or {}).get('learning')
                          == 'False', 10, 'frozen status')
        assert 'frozen by service' in listener.status('estimator')['paused']
        play(tmp_path, flights / 'b.csv', domain, start=17000.0, wait=1)
        listener.wait_for(lambda: ingested(listener) == N, 30, 'samples ingested')
        st = listener.status('estimator')
        assert st['samples_learned'] == '0'
        assert listener.call_trigger('/estimator/freeze', data=False).success
        play(tmp_path, flights / 'c.csv', domain, start=18000.0, wait=1)
        listener.wait_for(lambda: ingested(listener) == 2 * N, 30, 'second flight')
        assert listener.status('estimator')['samples_learned'] == str(N)
        n0 = len(listener.get('/modelerr/estimate'))
        assert listener.call_trigger('/estimator/solve_now').success
        listener.wait_for(lambda: len(listener.get('/modelerr/estimate')) > n0, 30, 'estimate')
        from modelerr_ros.core.samplelog import log_path, read_log
        from modelerr_ros.examples.f16 import f16_model
        samples = log_path(est_file)
        listener.wait_for(samples.exists, 10, 'the samples file')
        resp = listener.call_trigger('/estimator/reset')
        assert resp.success and f'forgot {2 * N} samples' in resp.message, resp.message
        assert f'kept beside it as {samples.name}.before-reset' in resp.message, resp.message
        listener.wait_for(lambda: ingested(listener) == 0, 10, 'reset')
        resp = listener.call_trigger('/estimator/solve_now')
        assert not resp.success and 'only 0 samples' in resp.message
    finally:
        proc.stop()
    assert 'Traceback' not in proc.log()
    assert f'(the file before was kept as {samples.name}.before-reset)' in proc.log(), proc.log()
    kept, _, _ = read_log(samples.with_name(samples.name + '.before-reset'), f16_model())
    assert sum(r.N for r, _, _ in kept) == 2 * N     # both flights, as before the reset
    now, _, _ = read_log(samples, f16_model())
    assert sum(r.N for r, _, _ in now) == 0


def test_shipped_configs_run_the_observer_and_rmi_equals_cli_monitor(tmp_path, domain,
                                                                     listener):
    """
    Run both nodes with the shipped params files as they are: the F-16 with its observer.

    The estimator's estimate equals `modelerr estimate` with config/f16_observer.yaml (and has
    its observer block), and the RMI node's intervals with it equal `modelerr monitor` on a
    noisy flight.
    """
    obs_model = str(CONFIG / 'f16_observer.yaml')
    flight = tmp_path / 'noisy.csv'
    modelerr('simulate', 'f16', '--noise', '-o', str(flight), '--duration', str(FLIGHT_S),
             '--seed', '24', cwd=tmp_path)
    est, rmi = start_nodes(tmp_path, 'obs', domain, {}, {},
                           cfg=(SHIPPED_EST_CFG, SHIPPED_RMI_CFG))
    try:
        n0 = len(listener.get('/modelerr/estimate'))
        play(tmp_path, flight, domain, start=20000.0)
        listener.wait_for(lambda: ingested(listener) == N, 30, 'noisy flight ingested')
        node_est = solve_and_match_cli(listener, tmp_path, [flight], 'cli_obs', model=obs_model)
        assert len(listener.get('/modelerr/estimate')) > n0
        assert node_est.observer is not None and node_est.settle > 0
        cli = json.loads((tmp_path / 'cli_obs.json').read_text())
        np.testing.assert_allclose(node_est.observer.L, cli['observer']['L'], rtol=1e-6)
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get(
            'estimate_switches') == '1', 20, 'RMI took the estimate')
        play(tmp_path, flight, domain, start=21000.0)
        listener.wait_for(lambda: (listener.status('rmi_monitor') or {}).get('samples')
                          == str(2 * N), 30, 'RMI saw every sample')
    finally:
        est.stop()
        rmi.stop()
    assert 'Traceback' not in est.log() + rmi.log(), est.log() + rmi.log()
    node_est.save(tmp_path / 'node_obs.json')
    out = tmp_path / 'monitor_obs.csv'
    modelerr('monitor', obs_model, str(tmp_path / 'node_obs.json'), str(flight), '-o', str(out),
             cwd=tmp_path)
    ref = read_monitor_csv(out)
    ivs, _ = intervals_between(listener, int(21000e9), int((21000 + FLIGHT_S) * 1e9))
    assert len(ivs) == N
    # the node publishes the settling samples' intervals (no alarm test); monitor writes no
    # rows for them: the rows are the node's from sample `settle` on
    S = node_est.settle
    assert len(ref['time']) == N - S and ref['time'][0] == pytest.approx(S * 0.2, abs=1e-9)
    for o, out_name in enumerate(['theta', 'q', 'alpha']):
        for field, col in (('lower', '_lower'), ('upper', '_upper'), ('nominal', '_nominal')):
            got = np.array([iv[field][o] for iv in ivs])[S:]
            # CSV holds 17 significant digits; the live path reorders a few sums
            np.testing.assert_allclose(got, ref[out_name + col], rtol=1e-9, atol=1e-13,
                                       err_msg=f'{out_name} {field}')
