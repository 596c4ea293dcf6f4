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
Stopping the nodes and what the estimator says about its solves.

Real DDS, separate processes.

* Ctrl-C (SIGINT) from any state: 20 trials, each with the estimator re-solving every 0.05 s on
  a stream of new samples (so a solve, a write of the estimate file or an estimate switch in
  the RMI node is nearly always under way) and a random stop time (seeded): both nodes exit
  0 without a traceback, and the estimate file and its samples file are whole.
* ``solve_now`` says what will happen, /diagnostics the outcome; a failed solve is not
  retried (nor logged again) before new samples arrive; ``reset`` clears the failure.
* ``learn_then_monitor`` solves once and publishes no further estimate.
"""

from dataclasses import replace
import json
import shutil
import threading
import time

import numpy as np
import pytest

from ros_helpers import (CONFIG, domain_id, EST_CFG, modelerr, node_listener, play, RMI_CFG,
                         set_parameters, start_node, write_params)

FLIGHT_S = 150.0
N = int(FLIGHT_S / 0.2) + 1
MODEL = str(CONFIG / 'f16_longitudinal.yaml')
TRIALS = 20
LONG_S = 7200.0


@pytest.fixture(scope='module')
def domain():
    return domain_id(37)


@pytest.fixture(scope='module')
def listener(domain):
    lis = node_listener(domain, 'estimate')
    yield lis
    lis.close()


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp('stop_flights')
    modelerr('simulate', 'f16', '-o', str(d / 'a.csv'), '--duration', str(FLIGHT_S),
             '--seed', '21', cwd=d)
    # the estimate and its samples file: the trials resume from them
    modelerr('estimate', MODEL, str(d / 'a.csv'), '-o', str(d / 'a.json'), cwd=d)
    # a 2 h flight for the stops made during a solve: a solve on 751 resumed samples takes a
    # few ms (warm-started), too short for /diagnostics to show it under way; on 36,000 it
    # takes a good part of a second
    modelerr('simulate', 'f16', '-o', str(d / 'long.csv'), '--duration', str(LONG_S),
             '--seed', '22', cwd=d)
    modelerr('estimate', MODEL, str(d / 'long.csv'), '-o', str(d / 'long.json'), cwd=d)
    return d


def status(listener, node):
    return listener.status(node) or {}


class Feeder:
    """Publishes a flight's messages from this test's node, paced, in a thread."""

    def __init__(self, listener, csv, rate):
        from modelerr_ros.core.records import read_csv
        from modelerr_ros.examples.f16 import f16_model
        from modelerr_ros.ingest import TopicRouter
        from modelerr_ros.nodes.common import stream_qos
        from modelerr_ros.signals import load_params_file, sampler_settings, signal_specs

        model = f16_model()
        params = load_params_file(CONFIG / 'signals.yaml')
        self.specs = signal_specs(model, params)
        router = TopicRouter(model, self.specs, sampler_settings(model, params))
        self.record = read_csv(csv, model)
        self.rate = rate
        self.pubs = {t: listener.node.create_publisher(cls, t, stream_qos(1000))
                     for t, cls in router.types.items()}
        self._stop = threading.Event()
        self._thread = None

    def matched(self, n):
        return all(p.get_subscription_count() >= n for p in self.pubs.values())

    def start(self, start_s):
        from modelerr_ros.player import record_messages

        def run():
            t0 = time.monotonic()
            for stamp, topic, msg in record_messages(self.record, self.specs,
                                                     int(start_s * 1e9)):
                if self._stop.is_set():
                    return
                delay = t0 + (stamp * 1e-9 - start_s) / self.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                self.pubs[topic].publish(msg)
        self._stop.clear()
        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def stop(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)


def clean_exit(proc):
    log = proc.log()
    assert proc.p.returncode == 0, f'exit code {proc.p.returncode}:\n{log}'
    for bad in ('Traceback', 'RCLError', 'context is invalid', 'not processed'):
        assert bad not in log, f'{bad!r} in the log:\n{log}'


def test_sigint_from_any_state_exits_cleanly(tmp_path, flights, domain, listener):
    from modelerr_ros.core.estimate import Estimate
    from modelerr_ros.core.stream import resume_samples, samples_path
    from modelerr_ros.examples.f16 import f16_model

    rng = np.random.default_rng(20261213)
    feeder = Feeder(listener, flights / 'a.csv', rate=10.0)
    model = f16_model()
    solving_at_stop = 0
    for trial in range(TRIALS):
        est_file = tmp_path / f'est{trial}.json'
        # every fourth stop is made during a solve: those trials resume a long flight
        resumed = flights / ('long.json' if trial % 4 == 0 else 'a.json')
        shutil.copy(resumed, est_file)
        shutil.copy(samples_path(resumed), samples_path(est_file))
        params = write_params(tmp_path / f'p{trial}.yaml', {
            'estimator': {'estimate_file': str(est_file), 'resume': True,
                          'solve_period_s': 0.05, 'diagnostics_period_s': 0.05,
                          'pause_on_alarm': False},
            'rmi_monitor': {'diagnostics_period_s': 0.05}})
        listener.msgs['/diagnostics'].clear()
        est = start_node('estimator', tmp_path, f'est{trial}', domain,
                         [*EST_CFG, params])
        rmi = start_node('rmi_monitor', tmp_path, f'rmi{trial}', domain,
                         [*RMI_CFG, params])
        try:
            listener.wait_for(lambda: feeder.matched(2), 30, 'both nodes subscribed')
            for node in ('estimator', 'rmi_monitor'):   # and matched on the nodes' side
                listener.wait_for(lambda: int(status(listener, node).get(
                    'signal_publishers', 0)) >= 1, 60, f'{node} matched to the publishers')
            listener.wait_for(lambda: status(listener, 'rmi_monitor').get('estimate_switches')
                              == '1', 30, 'the RMI node has the resumed estimate')
            feeder.start(10000.0 + 1000.0 * trial)
            listener.wait_for(lambda: int(status(listener, 'estimator').get('solves', 0)) >= 1,
                              30, 'the first solve on new samples')
            delay = rng.uniform(0.0, 1.5)   # the random stop time (any state)
            if trial % 4 == 0:
                # every fourth stop is made while the node reports a solve under way (a wait
                # on the node's state, not on timing), so that state is always exercised; the
                # long resumed flight makes its solves long enough to be seen
                listener.wait_for(lambda: status(listener, 'estimator').get('solving')
                                  == 'True', 30, 'a solve under way')
            else:
                time.sleep(delay)
            solving_at_stop += status(listener, 'estimator').get('solving') == 'True'
            for p in (est, rmi):
                p.p.send_signal(2)
            for p in (est, rmi):
                p.wait(60)
        finally:
            feeder.stop()
            est.stop()
            rmi.stop()
        clean_exit(est)
        clean_exit(rmi)
        # the files are whole, whatever the stop interrupted
        Estimate.load(est_file).check_model(model)
        assert sum(r.N for r, *_ in resume_samples(est_file, model).records) >= N
    # the states were exercised: a solve was under way at many of the stops
    assert solving_at_stop >= TRIALS // 4, solving_at_stop


def test_solve_now_answers_and_a_failed_solve_is_not_retried(tmp_path, flights, domain,
                                                             listener):
    """
    Solve a record cut mid-flight started from trim: infeasible, and not retried.

    solve_now queues it and says so; /diagnostics gives the failure; neither the timer nor
    solve_now retries it before new samples arrive (one failure line in the log); reset clears
    the failure.
    """
    from modelerr_ros.core.records import read_csv, write_record_csv
    from modelerr_ros.examples.f16 import f16_model

    model = f16_model()
    full = read_csv(flights / 'a.csv', model)
    cut = replace(full, time=full.time[400:] - full.time[400], u=full.u[400:], y=full.y[400:])
    write_record_csv(tmp_path / 'cut.csv', model, cut)
    params = write_params(tmp_path / 'p.yaml', {'estimator': {
        'solve_period_s': 1000.0, 'diagnostics_period_s': 0.1, 'pause_on_alarm': False}})
    est = start_node('estimator', tmp_path, 'est_fail', domain,
                     [*EST_CFG, params])
    try:
        listener.wait_for(lambda: status(listener, 'estimator'), 30, 'estimator status')
        resp = listener.call_trigger('/estimator/solve_now')
        assert not resp.success and resp.message == 'only 0 samples, need 10', resp.message
        play(tmp_path, tmp_path / 'cut.csv', domain, start=20000.0, wait=1)
        listener.wait_for(lambda: status(listener, 'estimator').get('samples_ingested')
                          == str(cut.N), 30, 'cut ingested')
        resp = listener.call_trigger('/estimator/solve_now')
        assert resp.success and resp.message.startswith(f'solve queued on {cut.N} samples'), \
            resp.message
        st = listener.wait_for(lambda: (s := status(listener, 'estimator')).get('_level') == 2
                               and s, 30, 'the failure on /diagnostics')
        assert st['_message'].startswith('last solve failed: ')
        assert st['last_outcome'].startswith(f'failed on {cut.N} samples')
        resp = listener.call_trigger('/estimator/solve_now')
        assert not resp.success and 'failed' in resp.message \
            and 'waiting for new samples' in resp.message, resp.message
        # the timer at 0.1 s: 20 status messages (2 s, about 20 ticks) and no retry
        (res,) = set_parameters(listener, '/estimator', {'solve_period_s': 0.1})
        assert res.successful, res.reason
        n = len(listener.get('/diagnostics'))
        listener.wait_for(lambda: len(listener.get('/diagnostics')) >= n + 20, 30,
                          '20 more status messages')
        assert est.log().count('failed') == 1, est.log()
        assert status(listener, 'estimator')['_level'] == 2
        resp = listener.call_trigger('/estimator/reset')
        assert resp.success, resp.message
        st = listener.wait_for(lambda: (s := status(listener, 'estimator')).get(
            'samples_ingested') == '0' and s, 10, 'reset in the status')
        assert st['_level'] != 2 and 'last solve failed' not in st['_message']
        assert 'last_error' not in st
    finally:
        est.stop()
    clean_exit(est)


def test_learn_then_monitor_solves_once(tmp_path, flights, domain, listener):
    """
    Learn 60 s of a 150 s flight with the timer at 0.1 s, then solve no more.

    One estimate (equal to `modelerr estimate` on those 60 s), then no solve and no
    publication while the rest of the flight and 2 more seconds of ticks go by; solve_now says
    learning is over.
    """
    from modelerr_ros.core.records import read_csv, write_record_csv
    from modelerr_ros.examples.f16 import f16_model
    from msg_adapters.encode import decode_estimate

    learn = 300
    model = f16_model()
    full = read_csv(flights / 'a.csv', model)
    first = replace(full, time=full.time[:learn], u=full.u[:learn], y=full.y[:learn])
    write_record_csv(tmp_path / 'first.csv', model, first)
    listener.msgs['/modelerr/estimate'].clear()
    params = write_params(tmp_path / 'p.yaml', {'estimator': {
        'mode': 'learn_then_monitor', 'learn_duration_s': learn * 0.2, 'solve_period_s': 0.1,
        'diagnostics_period_s': 0.1, 'pause_on_alarm': False}})
    est = start_node('estimator', tmp_path, 'est_ltm', domain,
                     [*EST_CFG, params])
    try:
        play(tmp_path, flights / 'a.csv', domain, start=30000.0, wait=1)
        listener.wait_for(lambda: status(listener, 'estimator').get('samples_ingested')
                          == str(N), 30, 'every sample')
        listener.wait_for(lambda: status(listener, 'estimator').get('final_estimate')
                          == 'True', 30, 'the final estimate')
        n = len(listener.get('/diagnostics'))
        listener.wait_for(lambda: len(listener.get('/diagnostics')) >= n + 20, 30,
                          '20 more status messages')
        st = status(listener, 'estimator')
        assert st['solves'] == '1' and st['samples_learned'] == str(learn)
        assert st['_level'] == 0 and 'learning over' in st['_message']
        resp = listener.call_trigger('/estimator/solve_now')
        assert not resp.success and 'learning is over' in resp.message, resp.message
    finally:
        est.stop()
    clean_exit(est)
    msgs = listener.get('/modelerr/estimate')
    assert len(msgs) == 1
    node_est = decode_estimate(msgs[0])
    out = tmp_path / 'first.json'
    modelerr('estimate', MODEL, str(tmp_path / 'first.csv'), '-o', str(out), cwd=tmp_path)
    ref = json.loads(out.read_text())
    # same rows (the samples after the learning are masked), same code: float rounding only
    np.testing.assert_allclose(node_est.tolerances, [p['tolerance'] for p in ref['parameters']],
                               rtol=1e-6, atol=1e-12)


HUNG_CLOSE = r"""
import sys, time
from rclpy.node import Node
from modelerr_ros.nodes import common

common.STOP_CLOSE_S = 1.0


class Hung(Node):
    def __init__(self):
        super().__init__('hung_close')
        if sys.argv[1:] == ['keeps-files']:
            self.exit_code = 0      # a node with files to write (as the estimator)
        self.create_timer(0.05, lambda: print('spinning', flush=True))

    def close(self):
        time.sleep(600)     # a close (or a teardown) that never ends


sys.exit(common.run(Hung))
"""


@pytest.mark.parametrize('kind, code', [('plain', 0), ('keeps-files', 1)],
                         ids=['no-files-exit-0', 'files-unwritten-exit-1'])
def test_a_stop_that_hangs_is_ended_with_the_stacks(tmp_path, domain, kind, code):
    import os
    import signal
    import subprocess
    import sys

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    p = subprocess.Popen([sys.executable, '-c', HUNG_CLOSE, kind], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert p.stdout.readline().strip() == 'spinning'   # the node is up and spinning
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    finally:
        p.kill()
    assert p.returncode == code, err
    assert time.monotonic() - t0 < 15.0
    assert 'warning: stop: the node did not close within 1 s of the signal' in err
    assert ('may not be written' in err) == bool(code), err
    assert 'in close' in err and 'Traceback' not in err    # where it hung, not an exception
