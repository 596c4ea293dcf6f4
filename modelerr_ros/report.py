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
Plain-text reports: the tables the command line and the demos print.

Used by :mod:`modelerr_ros.cli`, :mod:`modelerr_ros.demo` and :mod:`modelerr_ros.mission`;
it imports no other module of the package (the estimate to format is passed in).
"""

from __future__ import annotations

from typing import Sequence, TYPE_CHECKING

if TYPE_CHECKING:  # for the annotations only
    from .core.diagnose import Diagnosis
    from .core.estimate import Estimate


def table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """Plain-text table with right-aligned numeric columns."""
    def fmt(v: object) -> str:
        if isinstance(v, float):
            return f'{v:.4g}'
        return str(v)
    cells = [[fmt(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
              for i, h in enumerate(headers)]
    line = '  '.join(h.ljust(w) for h, w in zip(headers, widths))
    out = [line, '  '.join('-' * w for w in widths)]
    for r in cells:
        out.append('  '.join(c.rjust(w) if i else c.ljust(w)
                             for i, (c, w) in enumerate(zip(r, widths))))
    return '\n'.join(out)


def estimate_table(est: Estimate) -> str:
    """Format the estimate as a readable table."""
    rows = []
    for p in est.parameters:
        pct = (100 * p.tolerance / abs(p.nominal)) if p.nominal else float('nan')
        cpct = (100 * p.correction / abs(p.nominal)) if p.nominal else float('nan')
        rows.append([p.name, f'{p.matrix}[{p.row},{p.col}]', p.nominal, p.correction,
                     f'{cpct:+.2f}%', p.tolerance, f'{pct:.2f}%', p.variation])
    text = table(['entry', 'element', 'nominal', 'correction', 'corr %', 'tolerance', 'tol %',
                  'variation'], rows)
    lp, cov = est.lp, est.coverage
    text += (f'\nLP: {lp.status}, objective {lp.objective:.6g}, {lp.rows} rows '
             f'({lp.rows_positive} with residual, {lp.rows_used} used, {lp.rows_active} '
             f'active), {lp.iterations} solve(s), {lp.method}, {1e3 * lp.seconds:.1f} ms')
    if est.correction.enabled:
        text += (f'\ncorrection: {est.correction.iterations} iteration(s), '
                 f'{"converged" if est.correction.converged else "NOT converged"} '
                 f'(last step {est.correction.steps[-1]:.2e} relative)')
        if not est.correction.converged:
            text += (f'; the result is the last of {est.correction.iterations} iterations: '
                     f'raise --iterations (e.g. --iterations {2 * est.correction.iterations}) '
                     "or the model file's correction.iterations")
    if (est.parameters and all(p.tolerance == 0 for p in est.parameters)
            and lp.rows_positive == 0):
        text += ('\nevery tolerance is 0: the noise allowance covers every residual, so '
                 'the intervals are the nominal output +- the allowance alone; if the '
                 "allowance is larger than the sensors' noise, lower it (--noise or the "
                 "model file's noise) to learn the model's errors")
    text += (f'\ncoverage: {cov.samples} samples, {cov.outside} outside their intervals '
             f'({cov.rows_outside} rows)')
    if est.outliers:
        text += f'\noutliers rejected: {len(est.outliers)} row(s)'
        for o in est.outliers[:10]:
            text += (f'\n  {o.record} sample {o.sample} (t={o.time:.6g} s) {o.output}: ratio '
                     f'{o.ratio:.3g} vs neighbours {o.reference:.3g}')
        if len(est.outliers) > 10:
            text += f'\n  ... {len(est.outliers) - 10} more (see the JSON)'
    text += f'\ntotal {1e3 * est.timings.get("total", 0.0):.1f} ms'
    return text


def _pct(value: float) -> str:
    return '-' if value != value else f'{100 * value:+.1f}%'


def diagnosis_table(diag: 'Diagnosis') -> str:
    """
    Format a diagnosis: one row per entry, then the window, the alarm and the verdict.

    ``value`` and its interval are the entry's fit in the chosen hypothesis when it belongs to
    it, else its single-entry fit; ``fit`` is the share of the healthy model's residual sum the
    entry's single-entry hypothesis removes; ``*`` marks the isolated entries.
    """
    rows = []
    for e in diag.entries:
        h = abs(e.healthy) if e.healthy else float('nan')
        rows.append([('* ' if e.name in diag.isolated else '') + e.name, f'{e.healthy:.5g}',
                     f'{e.value:.5g}', f'{e.ci[0]:.5g} .. {e.ci[1]:.5g}', _pct(e.change_rel),
                     f'+-{100 * e.tolerance / h:.1f}%' if h == h else '-',
                     'yes' if e.outside_tolerance else 'no', f'{100 * e.fit:.1f}%'])
    text = table(['entry', 'healthy', 'value', '95 % interval', 'change', 'tolerance',
                  'outside', 'fit'], rows)
    onset = f'{diag.onset_s:g} s' + (' (estimated)' if diag.onset_estimated else '')
    alarm = 'none' if diag.alarm_s is None else f'{diag.alarm_s:g} s'
    text += (f'\nonset {onset}, first alarm {alarm}; fitted {diag.onset_s:g} .. '
             f'{diag.end_s:g} s ({diag.samples} samples, {diag.effective_samples:.0f} '
             'effective)')
    text += f'\nverdict: {diag.verdict}'
    return text
