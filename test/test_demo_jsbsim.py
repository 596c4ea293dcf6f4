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
``modelerr demo jsbsim``: one aircraft on short flights in-process, the bad input, the full run.

These tests need the ``jsbsim`` and ``plot`` extras (CI installs them).
"""

import contextlib
import io
import json
import re
import time

from modelerr_ros import cli
from modelerr_ros.core.estimate import Estimate
from modelerr_ros.jsbsim_demo import DAMAGED, HEALTHY, TRAINING
import numpy as np
import pytest

SHORT_S = 100.0   # the shortest flight the demo accepts: about 4 s for one aircraft


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope='module')
def short_run(tmp_path_factory):
    """Run the demo once on the c172p, flights of 100 s."""
    out = tmp_path_factory.mktemp('jsbsim_demo') / 'out'
    code, text, err = _run(['demo', 'jsbsim', '--out', str(out), '--aircraft', 'c172p',
                            '--duration', f'{SHORT_S:g}'])
    return out, code, text, err


def test_short_run_succeeds_and_writes_its_files(short_run):
    out, code, text, err = short_run
    assert code == 0, err
    folder = out / 'c172p'
    names = {p.name for p in folder.iterdir()}
    csvs = ({f'train_{f.stem}.csv' for f in TRAINING}
            | {f'heldout_{f.stem}.csv' for f in HEALTHY + DAMAGED})
    assert len(csvs) == 16     # every flight has a file of its own
    assert names == csvs | {'c172p_longitudinal.yaml', 'est.json', 'est_calm_only.json'}
    for name in csvs:
        header = (folder / name).read_text().splitlines()
        assert header[0] == 'time,elevator,theta,q,alpha'
        assert len(header) == 1 + int(SHORT_S / 0.1) + 1    # header + samples 0..100 s
    est = Estimate.load(folder / 'est.json')
    assert est.disturbance is not None and est.disturbance.calibrated
    assert [r.name for r in est.records] == [f'train_{f.stem}' for f in TRAINING]
    assert 'process_noise: learn' in (folder / 'c172p_longitudinal.yaml').read_text()
    png = out / 'jsbsim_c172p_turbulent_damage.png'
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert not (out / '737').exists()     # one aircraft asked for: one flown


def test_short_run_prints_a_row_per_held_out_flight(short_run):
    _, _, text, _ = short_run
    rows = [line.split() for line in text.splitlines() if line.startswith('heldout_')]
    assert [r[0] for r in rows] == [f'heldout_{f.stem}.csv' for f in HEALTHY + DAMAGED]
    for row, f in zip(rows, HEALTHY + DAMAGED):
        # onset: half the flight for damage, '-' for a healthy flight; alarm yes or no
        onset = f'{SHORT_S / 2:g}' if f.damage else '-'
        assert onset in row and ('yes' in row or 'no' in row), row
    # the tolerance table: one row per uncertain entry, and the ratio
    entries = ['X_V', 'Z_V', 'Z_alpha', 'Z_q', 'M_alpha', 'M_q', 'M_de']
    assert [line.split()[0] for line in text.splitlines()
            if line.split() and line.split()[0] in entries] == entries
    assert re.search(r'largest tolerance ratio [0-9.e+]+ \(required <= 2', text)


def test_the_demo_estimate_is_what_modelerr_estimate_gives(short_run, tmp_path):
    """The demo estimates as the command does: same CSVs, same model file, same estimate."""
    out, _, _, _ = short_run
    folder = out / 'c172p'
    again = tmp_path / 'again.json'
    code, _, err = _run(['estimate', str(folder / 'c172p_longitudinal.yaml'),
                         *[str(folder / f'train_{f.stem}.csv') for f in TRAINING],
                         '-o', str(again)])
    assert code == 0, err
    a = json.loads((folder / 'est.json').read_text())
    b = json.loads(again.read_text())
    for key in ('parameters', 'disturbance'):
        assert a[key] == b[key], key     # the same computation on the same data: exact


def test_short_run_validates_as_modelerr_validate(short_run, tmp_path):
    """The table's alarm column agrees with ``modelerr validate`` on the written files."""
    out, _, text, _ = short_run
    folder = out / 'c172p'
    rows = {line.split()[0]: line for line in text.splitlines() if line.startswith('heldout_')}
    for f in HEALTHY:
        name = f'heldout_{f.stem}.csv'
        code, vout, err = _run(['validate', str(folder / 'c172p_longitudinal.yaml'),
                                str(folder / 'est.json'), str(folder / name)])
        assert code == 0, err
        alarmed = re.search(rf'^heldout_{f.stem}\s+\d+\s+\d+\s+(\d+)', vout, re.M)
        says = ' yes ' in rows[name]
        assert alarmed is not None, vout
        assert (int(alarmed.group(1)) > 0) == says, (name, vout)


@pytest.mark.parametrize('flight', [DAMAGED[0], DAMAGED[-1], HEALTHY[-1]],
                         ids=['elevator', 'elevator-turbulent', 'healthy-turbulent'])
def test_window_test_ratio_is_the_window_alarm_of_the_intervals(short_run, flight):
    """The figure's lower panel: above 1 exactly where the intervals' window test alarms."""
    from modelerr_ros.core.disturbance import window_test_ratio
    from modelerr_ros.core.model import load_model
    from modelerr_ros.core.records import read_csv
    from modelerr_ros.core.rmi import alarm_rule, intervals

    folder = short_run[0] / 'c172p'
    model = load_model(folder / 'c172p_longitudinal.yaml')
    est = Estimate.load(folder / 'est.json')
    rec = read_csv(folder / f'heldout_{flight.stem}.csv', model)
    iv = intervals(est, rec)
    ratio = window_test_ratio(est, rec)
    assert ratio.shape == (rec.N, model.Q) and np.all(ratio >= 0)
    window = (ratio > 1).any(axis=1)
    np.testing.assert_array_equal(iv.alarm, alarm_rule(iv.outside, 3) | window)
    if flight.damage:
        assert window[rec.time >= SHORT_S / 2].any()   # the damage is seen by the window test


def test_window_test_ratio_needs_a_window_test():
    from modelerr_ros.core.disturbance import window_test_ratio
    from modelerr_ros.core.solver import tolerance_estimate
    from modelerr_ros.examples import f16

    model = f16.f16_model()
    est = tolerance_estimate(model, 0.05 * np.abs(model.nominal_values))
    rec, _ = f16.simulate(duration=5.0, seed=1, model=model)
    with pytest.raises(ValueError, match='no calibrated window test'):
        window_test_ratio(est, rec)


@pytest.mark.parametrize('argv,match', [
    (['--aircraft', 'nosuch'], r"no model file for 'nosuch': use c172p, 737"),
    (['--aircraft', 'c310'], r"no model file for 'c310'.*modelerr linearize jsbsim"),
    (['--aircraft', 'c172p,,737'], r'aircraft names separated by commas'),
    (['--aircraft', 'c172p,c172p'], r'names an aircraft twice'),
    (['--duration', '50'], r'--duration 50: demo jsbsim needs flights of at least 100 s'),
    (['--seed', '3'], r'--seed is for demo f16 and mission'),
], ids=['unknown', 'no-model-file', 'empty-name', 'twice', 'too-short', 'seed'])
def test_demo_jsbsim_bad_input(tmp_path, monkeypatch, argv, match):
    monkeypatch.chdir(tmp_path)
    t0 = time.monotonic()
    code, out, err = _run(['demo', 'jsbsim', '--out', 'demo', *argv])
    assert code == 2 and len(err.splitlines()) == 1, err
    assert re.search(match, err), err
    assert time.monotonic() - t0 < 5.0    # refused before anything flies (about 1 ms)
    assert list(tmp_path.iterdir()) == []


def test_aircraft_is_refused_for_the_other_demos(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = _run(['demo', 'f16', '--out', 'demo', '--aircraft', 'c172p'])
    assert code == 2 and len(err.splitlines()) == 1
    assert '--aircraft is for demo jsbsim, not demo f16' in err
    assert list(tmp_path.iterdir()) == []


def test_demo_without_jsbsim_stops_at_once(tmp_path, monkeypatch):
    """The missing extra is named before anything runs (the module finder says it is absent)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli, '_installed', lambda name: name != 'jsbsim')
    t0 = time.monotonic()
    code, out, err = _run(['demo', 'jsbsim', '--out', 'demo'])
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "needs 'jsbsim'" in err and "pip install 'modelerr_ros[jsbsim]'" in err
    assert time.monotonic() - t0 < 5.0
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_full_run_meets_the_requirements_on_both_aircraft(tmp_path):
    """The default run (500 s flights, c172p and 737): every held-out flight as required."""
    code, text, err = _run(['demo', 'jsbsim', '--out', str(tmp_path / 'out')])
    assert code == 0, err
    for aircraft in ('c172p', '737'):
        assert re.search(rf'{aircraft}: 10 of 10 held-out flights as required, largest '
                         r'tolerance ratio (?:1|1\.\d+|2)\b', text), text
        assert (tmp_path / 'out' / f'jsbsim_{aircraft}_turbulent_damage.png').is_file()
    rows = [line for line in text.splitlines() if line.startswith('heldout_')]
    assert len(rows) == 20 and not any('before onset' in r for r in rows)
    assert np.all([' no ' in r for r in rows if 'healthy' in r])
    # the diagnosis names the damaged entry, the elevator losses with their size (within 5
    # points: the commanded deflection is scaled, M_de by the same factor), in turbulence too
    for r in rows:
        if 'elevator' in r:
            factor = 0.7 if 'elev0.7' in r else 0.85
            got = re.search(r'M_de x(\d\.\d\d)$', r.rstrip())
            assert got and abs(float(got.group(1)) - factor) <= 0.05, r
        elif 'damping' in r:
            assert re.search(r'M_q x0\.\d\d$', r.rstrip()), r
        else:
            assert r.rstrip().endswith(' -'), r     # healthy: no alarm, nothing to diagnose
