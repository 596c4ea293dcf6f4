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
``modelerr plot``: a figure of the intervals that ``modelerr monitor`` wrote.

One panel per output: the measurement, the nominal (predicted) output, the interval as a band,
the samples outside their interval in red, and the alarm episodes shaded.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .core.errors import DataError


def read_intervals_csv(path: str | Path) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]],
                                                  np.ndarray]:
    """
    Read a ``modelerr monitor`` CSV.

    Returns
    -------
    time : ndarray (N,)
    outputs : dict
        Output name -> {'measured', 'nominal', 'lower', 'upper'} arrays (N,).
    alarm : ndarray (N,) of bool

    Raises
    ------
    DataError
        Not a monitor CSV (no ``time`` column or no ``<output>_lower`` / ``_upper`` pair).

    """
    p = Path(path)
    try:
        with open(p, newline='', encoding='utf-8-sig') as fh:
            rows = list(csv.reader(fh))
    except UnicodeDecodeError:
        raise DataError(f'{p}: not a text CSV file') from None
    if not rows or 'time' not in rows[0]:
        raise DataError(f'{p}: not an intervals CSV from modelerr monitor (no time column)')
    head = rows[0]
    try:
        data = np.array(rows[1:], dtype=float)
    except ValueError:
        raise DataError(f'{p}: non-numeric values; is it an intervals CSV from modelerr '
                        'monitor?') from None
    if data.ndim != 2 or data.shape[0] == 0 or data.shape[1] != len(head):
        raise DataError(f'{p}: no samples, or rows of a different length than the header')
    col = {h: data[:, i] for i, h in enumerate(head)}
    names = [h for h in head if f'{h}_lower' in col and f'{h}_upper' in col]
    if not names:
        raise DataError(f'{p}: no <output>_lower / <output>_upper columns: is it an intervals '
                        'CSV from modelerr monitor?')
    outputs = {n: {'measured': col[n], 'nominal': col.get(f'{n}_nominal', col[n] * np.nan),
                   'lower': col[f'{n}_lower'], 'upper': col[f'{n}_upper']} for n in names}
    alarm = col['alarm'] > 0 if 'alarm' in col else np.zeros(data.shape[0], dtype=bool)
    return col['time'], outputs, alarm


def _episodes(flag: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [start, end) where ``flag`` is true."""
    d = np.diff(np.concatenate([[0], flag.astype(int), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def plot_intervals_csv(path: str | Path, out: str | Path, title: str | None = None,
                       start: float | None = None, end: float | None = None) -> dict[str, int]:
    """
    Draw every output's interval from a monitor CSV into ``out`` (PNG, PDF or SVG).

    Parameters
    ----------
    path : str or Path
        The CSV written by ``modelerr monitor``.
    out : str or Path
        Figure file; the format follows its suffix.
    title : str, optional
        Figure title (default: the CSV's name).
    start, end : float, optional
        Time window to draw (s).

    Returns
    -------
    dict
        Output name -> samples outside the interval, plus ``'alarm'`` -> alarm samples.

    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    t, outputs, alarm = read_intervals_csv(path)
    keep = np.ones(t.size, dtype=bool)
    if start is not None:
        keep &= t >= start
    if end is not None:
        keep &= t <= end
    if not keep.any():
        raise DataError(f'no samples between {start} and {end} s in {path}')
    t, alarm = t[keep], alarm[keep]
    fig, axes = plt.subplots(len(outputs), 1, figsize=(10, 2.4 * len(outputs) + 0.6),
                             sharex=True, squeeze=False)
    counts: dict[str, int] = {}
    for ax, (name, v) in zip(axes[:, 0], outputs.items()):
        y, lo, hi, nom = (v[k][keep] for k in ('measured', 'lower', 'upper', 'nominal'))
        ax.fill_between(t, lo, hi, color='tab:blue', alpha=0.25, lw=0, label='interval')
        ax.plot(t, nom, color='tab:blue', lw=0.8, ls='--', label='nominal')
        ax.plot(t, y, color='black', lw=0.8, label='measured')
        out_mask = (y < lo) | (y > hi)
        counts[name] = int(out_mask.sum())
        if out_mask.any():
            ax.plot(t[out_mask], y[out_mask], 'o', color='tab:red', ms=2.5,
                    label=f'outside ({counts[name]})')
        for a, b in _episodes(alarm):
            ax.axvspan(t[a], t[min(b, t.size - 1)], color='tab:red', alpha=0.12, lw=0)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
        ax.legend(loc='upper right', fontsize=7, ncol=4)
    counts['alarm'] = int(alarm.sum())
    axes[-1, 0].set_xlabel('time (s)')
    n_ep = len(_episodes(alarm))
    first = f', first at {t[alarm][0]:.1f} s' if alarm.any() else ''
    fig.suptitle(f'{title or Path(path).name}: {counts["alarm"]} alarm samples in {n_ep} '
                 f'episode(s){first} (shaded)', fontsize=10)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return counts
