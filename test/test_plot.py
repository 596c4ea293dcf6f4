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

"""``modelerr plot``: the figure of a monitor CSV, its counts, and bad input."""

import csv

from modelerr_ros.cli import main
import numpy as np
import pytest


@pytest.fixture(scope='module')
def monitor_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp('plot')
    model = 'config/f16_longitudinal.yaml'
    for args in (['simulate', 'f16', '-o', str(d / 'a.csv'), '--duration', '60', '--seed', '1'],
                 ['simulate', 'f16', '-o', str(d / 'b.csv'), '--duration', '60', '--seed', '2'],
                 ['estimate', model, str(d / 'a.csv'), '-o', str(d / 'a.json')],
                 ['monitor', model, str(d / 'a.json'), str(d / 'b.csv'), '-o',
                  str(d / 'mon.csv')]):
        assert main(args) == 0
    return d / 'mon.csv'


def test_plot_counts_match_the_csv(monitor_csv, capsys):
    out = monitor_csv.with_name('fig.png')
    assert main(['plot', str(monitor_csv), '-o', str(out)]) == 0
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    with open(monitor_csv) as fh:
        rows = list(csv.reader(fh))
    col = {h: np.array([float(r[i]) for r in rows[1:]]) for i, h in enumerate(rows[0])}
    text = capsys.readouterr().out
    for name in ('theta', 'q', 'alpha'):
        outside = int(np.sum((col[name] < col[name + '_lower'])
                             | (col[name] > col[name + '_upper'])))
        assert f'{name}: {outside} outside' in text
    assert f'{int(col["alarm"].sum())} alarm samples' in text


@pytest.mark.parametrize('content, args, match', [
    ('a,b\n1,2\n', [], 'no time column'),
    ('time,theta\n0,1\n', [], 'no <output>_lower'),
    ('time,theta,theta_lower,theta_upper\n0,x,1,2\n', [], 'non-numeric values'),
    ('time,theta,theta_lower,theta_upper\n0,1,0,2\n', ['--start', '5'], 'no samples between'),
    ('time,theta,theta_lower,theta_upper\n0,1,0,2\n', ['-o', 'fig.jpg'], 'use a .png'),
], ids=['no-time', 'no-bounds', 'text', 'empty-window', 'format'])
def test_plot_bad_input(tmp_path, capsys, content, args, match):
    src = tmp_path / 'iv.csv'
    src.write_text(content)
    assert main(['plot', str(src), *args]) == 2
    err = capsys.readouterr().err
    assert match in err and err.count('\n') == 1
    assert not (tmp_path / 'iv.png').exists()


def test_version_and_help_show_defaults(capsys):
    from modelerr_ros import __version__

    with pytest.raises(SystemExit) as exc:
        main(['--version'])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f'modelerr {__version__}'
    with pytest.raises(SystemExit):
        main(['estimate', '--help'])
    text = ' '.join(capsys.readouterr().out.split())
    assert '-k K alarm persistence for calibration (default: 3)' in text
    assert 'correction.iterations, 5 when absent' in text


def test_plot_outputs_writes_each_note_on_the_top_panel(tmp_path, monkeypatch):
    """The mission figure's diagnoses: one annotation per note, on the first panel only."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.figure

    from modelerr_ros import demo
    from modelerr_ros.core.rmi import Intervals

    t = np.arange(0.0, 20.0, 0.2)
    y = np.column_stack([np.sin(t), np.cos(t)])
    iv = Intervals(time=t, y=y, nominal=y, lower=y - 0.1, upper=y + 0.1,
                   outside=np.zeros_like(y, dtype=bool), alarm=t > 10.0)
    seen = []
    save = matplotlib.figure.Figure.savefig

    def spy(fig, *args, **kw):
        seen.extend([[a.get_text() for a in ax.texts] for ax in fig.axes])
        return save(fig, *args, **kw)
    monkeypatch.setattr(matplotlib.figure.Figure, 'savefig', spy)
    notes = [(10.2, 'alarm 10.2 s\ndiagnosis: M_de x0.58'), (15.0, 'second')]
    demo.plot_outputs(tmp_path / 'f.png', iv, ['y1', 'y2'], 'title', onset=(10.0,),
                      notes=notes)
    assert seen == [[text for _, text in notes], []]
    assert (tmp_path / 'f.png').stat().st_size > 5_000
