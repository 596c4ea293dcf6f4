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

from modelerr_ros.examples import f16
from modelerr_ros.progress import Progress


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
