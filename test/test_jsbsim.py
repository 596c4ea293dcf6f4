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
The JSBSim testbed: trim, FGLinearization model, simulator, CLI (short flights).

These tests need the ``jsbsim`` extra (CI installs it).
"""

from pathlib import Path
import sys

from modelerr_ros import cli
from modelerr_ros.core.model import load_model, model_from_dict
from modelerr_ros.examples import jsbsim as J
import numpy as np
import pytest
import scipy.linalg

REPO = Path(__file__).resolve().parents[1]
AIRCRAFT = [('c172p', 100.0, 4500.0), ('737', 250.0, 5000.0)]
IDS = ['c172p', '737']


@pytest.fixture(scope='module', params=AIRCRAFT, ids=IDS)
def lin(request):
    """Linearise each aircraft once."""
    ac, v, h = request.param
    return J.linearize(ac, v, h)


def _lsim(A, B, C, u, dt):
    """Zero-order-hold response of the linear model from x = 0."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * dt)
    Ad, Bd = E[:n, :n], E[:n, n]
    x = np.zeros(n)
    out = np.empty((len(u), C.shape[0]))
    for k, uk in enumerate(u):
        out[k] = C @ x
        x = Ad @ x + Bd * uk
    return out


def _fit(y, yh):
    return 100.0 * (1.0 - np.linalg.norm(y - yh) / np.linalg.norm(y - y.mean()))


def test_model_file_loads_with_the_seven_entries_and_the_observer(lin):
    model = model_from_dict(J.model_dict(lin), source='test')
    assert model.states == J.STATES and model.outputs == J.OUTPUTS
    assert model.entry_names == tuple(u[0] for u in J.UNCERTAIN)
    assert model.observer is not None and model.observer.learn
    assert model_from_dict(J.model_dict(lin, observer=False), source='t').observer is None


def test_elevator_column_matches_an_independent_central_difference(lin):
    # the pitch acceleration of +-0.5 deg of elevator from trim, time frozen: M_de per deg
    # (a few frozen runs: JSBSim's alpha-dot, in the Cm_alphadot term, lags one run)
    ac = lin.point.aircraft
    fdm, point = J.trim(ac, lin.point.speed_kt, lin.point.altitude_ft)
    qdd = []
    fdm.suspend_integration()
    for de in (0.5, -0.5):
        fdm['fcs/elevator-cmd-norm'] = de / point.elevator_gain_deg
        for _ in range(5):
            fdm.run()
        qdd.append(np.degrees(fdm['accelerations/qdot-rad_sec2']))
    m_de = (qdd[0] - qdd[1]) / 1.0
    # rtol: the two differences use steps of 1e-4 and ~0.03 normalised command (the FCS
    # map and the aerodynamics are close to linear there)
    np.testing.assert_allclose(lin.B[3, 0], m_de, rtol=2e-3)
    assert lin.B[3, 0] < 0   # trailing edge down pitches the nose down


def test_calm_flight_theta_and_q_fit_by_the_linear_model(lin):
    p = lin.point
    rec, truth = J.simulate(p.aircraft, p.speed_kt, p.altitude_ft, duration=60.0, seed=2,
                            noise=False)
    d = J.model_dict(lin)
    yh = _lsim(lin.A, lin.B, np.array(d['C'], float), rec.u[:, 0], J.DT)
    fits = [_fit(rec.y[:, i], yh[:, i]) for i in range(2)]
    assert min(fits) >= 90.0, fits   # measured 95-97 % on 500 s flights
    # the commanded deflection is the one the FCS gives (calm, no damage), one sample late
    np.testing.assert_allclose(truth['elevator_deg'][1:], rec.u[:-1, 0], atol=1e-9)


def test_same_seed_same_flight_other_seed_other_flight():
    a, _ = J.simulate('c172p', duration=20.0, seed=5, turbulence='light')
    b, _ = J.simulate('c172p', duration=20.0, seed=5, turbulence='light')
    c, _ = J.simulate('c172p', duration=20.0, seed=6, turbulence='light')
    assert np.array_equal(a.u, b.u) and np.array_equal(a.y, b.y)
    assert not np.array_equal(a.y, c.y) and not np.array_equal(a.u, c.u)


def test_same_seed_same_csv_through_the_cli(tmp_path):
    args = ['simulate', 'jsbsim', '--aircraft', 'c172p', '--duration', '15', '--seed', '4',
            '--turbulence', 'light', '--damage', 'elevator=0.7@5']
    assert cli.main(args + ['-o', str(tmp_path / 'a.csv')]) == 0
    assert cli.main(args + ['-o', str(tmp_path / 'b.csv')]) == 0
    a = (tmp_path / 'a.csv').read_bytes()
    assert a == (tmp_path / 'b.csv').read_bytes()
    assert a.splitlines()[0] == b'time,elevator,theta,q,alpha'
    assert len(a.splitlines()) == 1 + 151


@pytest.mark.parametrize('spec', ['elevator=0.7@20', 'pitch_damping=0.5@20'],
                         ids=['elevator', 'pitch_damping'])
def test_damage_changes_the_response_after_its_time_only(spec):
    healthy, _ = J.simulate('c172p', duration=40.0, seed=7)
    hurt, _ = J.simulate('c172p', duration=40.0, seed=7, damage=[J.parse_damage(spec)])
    k = int(round(20.0 / J.DT))   # the sample at 20 s is the last one before the damage acts
    assert np.array_equal(healthy.y[:k + 1], hurt.y[:k + 1])
    assert np.array_equal(healthy.u, hurt.u)   # the record keeps the commanded elevator
    # atol: 5 sensor sigmas of q, far above what rounding could give
    assert np.max(np.abs(healthy.y[k + 1:, 1] - hurt.y[k + 1:, 1])) > 5 * J.SENSOR_SIGMA['q']


def test_elevator_damage_scales_the_deflection_not_the_record():
    rec, truth = J.simulate('c172p', duration=30.0, seed=3, noise=False,
                            damage=[J.parse_damage('elevator=0.7@10')])
    k = int(round(10.0 / J.DT))
    np.testing.assert_allclose(truth['elevator_deg'][k + 1:], 0.7 * rec.u[k:-1, 0],
                               atol=1e-9)   # exact through the FCS map, but for rounding


def test_no_turbulence_no_gusts_light_turbulence_about_3_fps():
    _, calm = J.simulate('c172p', duration=30.0, seed=1, turbulence='none')
    assert np.all(calm['gust'] == 0.0)
    _, light = J.simulate('c172p', duration=60.0, seed=1, turbulence='light')
    # measured 3.0-3.5 ft/s per axis on 500 s flights; a 60 s flight's estimate scatters more
    assert np.all((light['gust_sigma'] > 1.5) & (light['gust_sigma'] < 5.0)), \
        light['gust_sigma']


@pytest.mark.parametrize('name,ac,v,h', [('c172p_longitudinal.yaml', 'c172p', 100, 4500),
                                         ('737_longitudinal.yaml', '737', 250, 5000)],
                         ids=IDS)
def test_shipped_model_files_are_what_linearize_writes(tmp_path, name, ac, v, h):
    out = tmp_path / name
    assert cli.main(['linearize', 'jsbsim', ac, '--speed-kt', str(v), '--altitude-ft', str(h),
                     '-o', str(out)]) == 0
    new, shipped = load_model(out), load_model(REPO / 'config' / name)
    # rtol: the file keeps 7 significant digits; JSBSim's arithmetic is deterministic
    np.testing.assert_allclose(new.A, shipped.A, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(new.B, shipped.B, rtol=1e-6, atol=1e-12)
    assert 'Generated by: modelerr linearize jsbsim' in out.read_text()


BAD = [
    (['linearize', 'jsbsim', 'nosuch', '-o', 'm.yaml'], r"unknown aircraft 'nosuch'.*c172p"),
    (['linearize', 'jsbsim', '../c172p', '-o', 'm.yaml'], r'unknown aircraft'),
    (['linearize', 'jsbsim', 'c172p', '--speed-kt', '400', '--altitude-ft', '4500', '-o',
      'm.yaml'], r'c172p cannot be trimmed in level flight at 400 kt, 4500 ft'),
    (['linearize', 'jsbsim', 'c172p', '--speed-kt', 'nan', '-o', 'm.yaml'], r'speed nan kt'),
    (['simulate', 'jsbsim', '--aircraft', 'c172p', '--speed-kt', '400', '-o', 'f.csv'],
     r'cannot be trimmed .* 400 kt, 4500 ft'),
    (['simulate', 'jsbsim', '--aircraft', 'nosuch', '-o', 'f.csv'], r'unknown aircraft'),
    (['simulate', 'jsbsim', '-o', 'f.csv'], r'needs --aircraft'),
    (['simulate', 'jsbsim', '--aircraft', 'c310', '-o', 'f.csv'],
     r'c310 has no default flight condition'),
    (['simulate', 'jsbsim', '--aircraft', 'c172p', '--damage', 'elevator=0.7', '-o',
      'f.csv'], r'must look like KIND=FACTOR@T'),
    (['simulate', 'jsbsim', '--aircraft', 'c172p', '--damage', 'M_de=0.7@10', '-o', 'f.csv'],
     r"'M_de' is not a kind of damage"),
    (['simulate', 'jsbsim', '--aircraft', 'c172p', '--damage', 'elevator=-1@10', '-o',
      'f.csv'], r'FACTOR must be between 0 and'),
    (['simulate', 'jsbsim', '--aircraft', 'c172p', '--duration', '30', '--damage',
      'elevator=0.7@250', '-o', 'f.csv'], r'not before the end of the 30 s flight'),
    (['simulate', 'jsbsim', '--aircraft', 'c172p', '--turbulence', 'severe', '-o', 'f.csv'],
     r'invalid choice'),
    (['simulate', 'jsbsim', '--aircraft', 'c172p', '--noise', '-o', 'f.csv'],
     r'--noise is for simulate f16'),
    (['simulate', 'f16', '--aircraft', 'c172p', '-o', 'f.csv'], r'--aircraft is for simulate'),
]


@pytest.mark.parametrize('argv,match', BAD, ids=[f'bad{i}' for i in range(len(BAD))])
def test_bad_input_exits_2_with_one_line(tmp_path, monkeypatch, capsys, argv, match):
    import re

    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and re.search(match, err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == []   # nothing written


def test_jsbsim_missing_names_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, 'jsbsim', None)   # import jsbsim raises ImportError
    with pytest.raises(Exception, match=r"pip install 'modelerr_ros\[jsbsim\]'"):
        J.jsbsim_root()
    assert cli.main(['linearize', 'jsbsim', 'c172p', '-o', str(tmp_path / 'm.yaml')]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'modelerr_ros[jsbsim]' in err


def test_bag_carries_si_units_and_reads_back_as_the_csv(tmp_path):
    import argparse

    from modelerr_ros.core.records import read_csv

    bag, csv = tmp_path / 'bag', tmp_path / 'f.csv'
    assert cli.main(['simulate', 'jsbsim', '--aircraft', 'c172p', '--duration', '20',
                     '--seed', '8', '--bag', str(bag), '-o', str(csv)]) == 0
    model = load_model(REPO / 'config' / 'c172p_longitudinal.yaml')
    args = argparse.Namespace(signals=str(REPO / 'config' / 'jsbsim_signals.yaml'))
    recs = cli._load_records(model, [str(bag)], args)
    ref = read_csv(csv, model)
    assert len(recs) == 1 and recs[0].N == ref.N
    # rtol: deg -> rad -> deg and the quaternion round trip (a few ulps)
    np.testing.assert_allclose(recs[0].y, ref.y, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(recs[0].u, ref.u, rtol=1e-9, atol=1e-12)


def test_the_testbed_opens_no_socket_and_writes_no_log(tmp_path, monkeypatch):
    import psutil

    monkeypatch.chdir(tmp_path)
    before = {c.laddr for c in psutil.Process().net_connections(kind='inet')}
    fdm, _ = J.trim('737')           # its XML declares input sockets on ports 5137 and 5139
    fdm.run()
    fdm2, _ = J.trim('c310', 100.0, 5000.0)   # its XML logs to C310.csv in the working folder
    for _ in range(20):
        fdm2.run()
    after = {c.laddr for c in psutil.Process().net_connections(kind='inet')}
    assert after - before == set()
    assert list(tmp_path.iterdir()) == []
