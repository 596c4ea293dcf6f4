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

"""Progress reports: quiet for short work, lines off a terminal, a tqdm bar on one."""

import io
import json
from pathlib import Path

from modelerr_ros.examples import f16
from modelerr_ros.progress import Progress
import numpy as np
import pytest


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self):
        return True


def test_lines_when_not_a_terminal():
    out = io.StringIO()
    with Progress('simulate', 1000, 'samples', stream=out, delay=0.0, every=0.0) as bar:
        for k in (100, 500, 1000):
            bar.update(k)
    lines = out.getvalue().splitlines()
    assert [ln.split()[1] for ln in lines] == ['100/1,000', '500/1,000', '1,000/1,000']
    assert lines[-1].startswith('simulate: 1,000/1,000 samples (100 %')


def test_short_work_and_quiet_print_nothing():
    out = io.StringIO()
    with Progress('x', 10, stream=out, delay=60.0, every=0.0) as bar:
        bar.update(10)
    with Progress('x', 10, stream=out, enabled=False, delay=0.0, every=0.0) as bar:
        bar.update(10)
    assert out.getvalue() == ''


def test_a_bar_on_a_terminal():
    out = Terminal()
    with Progress('simulate', 50, 'samples', stream=out, delay=0.0) as bar:
        bar.update(50)
    assert 'simulate' in out.getvalue() and '50' in out.getvalue()


def test_simulate_reports_every_sample():
    seen = []
    rec, _ = f16.simulate(duration=20.0, seed=1, progress=lambda d, t: seen.append((d, t)))
    assert seen[-1] == (rec.N, rec.N)
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)


# ------------------------------------------------------------- long commands report progress
def test_estimate_reports_stages_and_gives_the_same_result(f16_flight):
    """progress(stage, done, total) is only told: the estimate is the same without it."""
    from modelerr_ros.core.solver import estimate
    model, rec, _ = f16_flight
    seen = []
    with_cb = estimate(model, [rec], progress=lambda *a: seen.append(a))
    plain = estimate(model, [rec])
    np.testing.assert_array_equal(with_cb.tolerances, plain.tolerances)
    assert with_cb.correction.steps == plain.correction.steps
    assert with_cb.lp.objective == plain.lp.objective
    stages = [s for s, _, _ in seen]
    it = with_cb.correction.iterations
    assert stages[0] == 'sensitivities' and stages.count('correction') == it + 1
    assert [d for s, d, _ in seen if s == 'correction'] == list(range(it + 1))
    assert [d for s, d, _ in seen if s == 'LP rounds'] == list(range(1, with_cb.lp.iterations
                                                                     + 1))


@pytest.fixture(scope='module')
def flight_files(tmp_path_factory):
    from modelerr_ros.core.records import write_record_csv
    d = tmp_path_factory.mktemp('progress')
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=120.0, seed=3, model=model)
    write_record_csv(d / 'flight.csv', model, rec)
    return d, str(Path(__file__).parents[1] / 'config' / 'f16_longitudinal.yaml')


def run_cli(monkeypatch, capsys, mode, *args):
    from modelerr_ros import cli
    monkeypatch.setenv('MODELERR_PROGRESS', mode)
    code = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    assert code == 0, out.err
    return out


@pytest.mark.parametrize('command', ['estimate', 'monitor', 'validate'])
def test_commands_print_progress_when_forced_and_results_do_not_change(
        flight_files, monkeypatch, capsys, command):
    d, model = flight_files
    run_cli(monkeypatch, capsys, 'never', 'estimate', model, d / 'flight.csv', '-o',
            d / 'est.json')
    outs = {}
    for mode in ('always', 'never'):
        if command == 'estimate':
            args = ['estimate', model, d / 'flight.csv', '-o', d / f'est_{mode}.json']
        elif command == 'monitor':
            args = ['monitor', model, d / 'est.json', d / 'flight.csv', '-o',
                    d / f'mon_{mode}.csv']
        else:
            args = ['validate', model, d / 'est.json', d / 'flight.csv']
        outs[mode] = run_cli(monkeypatch, capsys, mode, *args)
    expected = {'estimate': ['estimate: sensitivities: 1/1 records',
                             'estimate: correction: 1/', 'estimate: LP rounds: 1 rounds'],
                'monitor': ['monitor: intervals: 1/1 records', 'monitor: write: 601/601 rows'],
                'validate': ['validate: healthy records: 1/1 records']}[command]
    for text in expected:
        assert text in outs['always'].err
    assert outs['never'].err == ''
    if command == 'estimate':
        a, b = (json.loads((d / f'est_{m}.json').read_text()) for m in ('always', 'never'))
        a.pop('timings', None), b.pop('timings', None)
        a['lp'].pop('seconds'), b['lp'].pop('seconds')
        assert a == b
    elif command == 'monitor':
        assert (d / 'mon_always.csv').read_bytes() == (d / 'mon_never.csv').read_bytes()
    else:
        assert outs['always'].out == outs['never'].out


def test_bag_read_reports_messages(tmp_path):
    """read_bag's progress(done, total) ends at every message read on the topics."""
    pytest.importorskip('rosbags')
    from modelerr_ros.bag import read_bag, write_bag
    from modelerr_ros.player import record_messages
    from modelerr_ros.signals import load_params_file, sampler_settings, signal_specs
    model = f16.f16_model()
    rec, _ = f16.simulate(duration=20.0, seed=1, model=model)
    params = load_params_file(Path(__file__).parents[1] / 'config' / 'signals.yaml')
    specs = signal_specs(model, params)
    for sp in specs:
        sp.bind()
    write_bag(tmp_path / 'bag', record_messages(rec, specs, 10**12))
    seen = []
    recs, report = read_bag(model, tmp_path / 'bag', signal_specs(model, params),
                            sampler_settings(model, params),
                            progress=lambda d, t: seen.append((d, t)))
    plain, _ = read_bag(model, tmp_path / 'bag', signal_specs(model, params),
                        sampler_settings(model, params))
    assert seen[-1] == (report.messages, report.messages) and report.messages > 0
    np.testing.assert_array_equal(recs[0].y, plain[0].y)
