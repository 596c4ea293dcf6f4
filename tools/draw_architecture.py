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
Draw docs/architecture.png: the layers of modelerr_ros and the data path through them.

Usage: ``python tools/draw_architecture.py [-o docs/architecture.png]`` (needs matplotlib).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
from matplotlib.patches import FancyBboxPatch
import matplotlib.pyplot as plt

# (title, modules, detail), top to bottom along the data path
LAYERS = [
    ('ROS 2 messages · CSV records · rosbag2 bags', 'topics, *.csv, bag folders / .mcap / .db3',
     'inputs u(p) and outputs y(p) of the model'),
    ('msg_adapters', 'msg_adapters/fields.py, modelerr_ros/ingest.py, signals.py',
     'field paths and scales: a message field -> one model signal'),
    ('Sampler', 'core/sampler.py, core/records.py',
     'signals on the model grid by stamp: hold inputs, nearest/linear outputs, gaps'),
    ('StreamingEstimator / sensitivities', 'core/stream.py, core/sensitivity.py, observer.py',
     'nominal response, exact ZOH sensitivities S, R (open loop or predictor)'),
    ('solver: correction, LP', 'core/solver.py, correction.py, lp.py (HiGHS)',
     'Gauss-Newton constant correction, tolerance LP by constraint generation'),
    ('Estimate', 'core/estimate.py (+ .samples.npz)',
     'corrected model, tolerances, noise allowance, margin, observer gain'),
    ('RMI monitor', 'core/rmi.py (intervals, IntervalMonitor), core/validate.py',
     'interval y_n ± (M Σ|coef| t + ν) per sample and output'),
    ('alarms', 'modelerr/alarm, intervals.csv, validate tables',
     'k consecutive samples outside: alarm; delays on faulty records'),
]

# front end: (title, modules, the layers it drives)
FRONTS = [
    ('modelerr CLI', 'cli.py, report.py, plot.py,\nops.py, demo.py, mission.py',
     'CSV or bag -> records -> batch\nsensitivities -> solver -> RMI'),
    ('ROS 2 nodes', 'nodes/estimator.py (learn, solve)\nnodes/rmi_monitor.py (monitor)',
     'messages -> adapters -> Sampler ->\nStreamingEstimator / IntervalMonitor'),
    ('bag tools', 'bag.py, player.py: read, write,\nreplay, record, publish',
     'bag -> adapters -> Sampler -> records;\nrecords -> stamped messages'),
    ('fleet (Dask)', 'fleet.py: estimate, validate,\ncross-validate on a cluster',
     'records and rows on the workers,\nthe LP on the driver'),
]


def draw(out: Path) -> None:
    """Draw the figure and save it to ``out``."""
    matplotlib.use('Agg')
    fig, ax = plt.subplots(figsize=(12, 9.2))
    ax.set_xlim(0, 12)
    ax.set_ylim(0, 9.2)
    ax.axis('off')
    h, gap, top = 0.78, 0.28, 8.55
    x0, w = 0.3, 7.2
    core = {2, 3, 4, 5, 6}
    ys = []
    for i, (title, modules, detail) in enumerate(LAYERS):
        y = top - i * (h + gap) - h
        ys.append(y)
        color = '#dbe9f6' if i in core else ('#f3f3f3' if i in (0, 7) else '#e6f2e1')
        ax.add_patch(FancyBboxPatch((x0, y), w, h, boxstyle='round,pad=0.02,rounding_size=0.08',
                                    fc=color, ec='#4a6fa5' if i in core else '#666666', lw=1.2))
        ax.text(x0 + 0.15, y + h - 0.22, title, fontsize=11.5, weight='bold', va='center')
        ax.text(x0 + 0.15, y + h - 0.49, modules, fontsize=8.8, family='monospace',
                va='center', color='#333333')
        ax.text(x0 + 0.15, y + 0.12, detail, fontsize=8.8, va='center', color='#555555',
                style='italic')
        if i:
            ax.annotate('', xy=(x0 + w / 2, y + h), xytext=(x0 + w / 2, y + h + gap),
                        arrowprops={'arrowstyle': '-|>', 'color': '#333333', 'lw': 1.4})
    # the core bracket
    yb, yt = ys[6], ys[2] + h
    ax.plot([x0 - 0.12] * 2, [yb, yt], color='#4a6fa5', lw=2.5)
    ax.text(x0 - 0.2, (yb + yt) / 2, 'modelerr_ros/core (numpy + scipy only)', rotation=90,
            va='center', ha='right', fontsize=9, color='#4a6fa5')
    # front ends at the right: what each one is and which layers it drives
    fx, fw = 8.3, 3.55
    step = 1.9
    for j, (title, detail, uses) in enumerate(FRONTS):
        y = top - j * step - 1.75
        ax.add_patch(FancyBboxPatch((fx, y), fw, 1.6,
                                    boxstyle='round,pad=0.02,rounding_size=0.08',
                                    fc='#fbeee0', ec='#b5651d', lw=1.2))
        ax.text(fx + 0.15, y + 1.33, title, fontsize=11.5, weight='bold', va='center')
        ax.text(fx + 0.15, y + 0.88, detail, fontsize=8.6, va='center', family='monospace')
        ax.text(fx + 0.15, y + 0.3, uses, fontsize=8.6, va='center', color='#7a4210',
                style='italic')
    ax.text(fx, top - len(FRONTS) * step - 0.05,
            'front ends: thin layers over the same\npath, so the CLI, the nodes and the bag\n'
            'tools give the same samples, estimates\nand intervals for the same data',
            fontsize=9, va='top', color='#444444')
    ax.set_title('modelerr_ros: layers and the data path', fontsize=14, weight='bold')
    fig.savefig(out, dpi=110, bbox_inches='tight')
    plt.close(fig)


def main() -> None:
    """Parse the command line and draw."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('-o', '--output', type=Path,
                        default=Path(__file__).resolve().parent.parent / 'docs' /
                        'architecture.png')
    args = parser.parse_args()
    draw(args.output)
    print(f'wrote {args.output}')


if __name__ == '__main__':
    main()
