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
Progress of long commands: a tqdm bar on a terminal, a line every few seconds otherwise.

Nothing is shown for work that ends within ``delay`` seconds, so short commands stay quiet.
The core never prints: it takes a plain callback, ``progress(done, total)`` for one task (the
command line passes :meth:`Progress.callback`) or ``progress(stage, done, total)`` for work in
stages such as an estimate (the command line passes a :class:`Stages`).

The environment variable ``MODELERR_PROGRESS`` overrides the defaults: ``always`` reports every
update at once, on any stream (tests, logs); ``never`` reports nothing.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Callable, TextIO

ENV = 'MODELERR_PROGRESS'


def _forced() -> str:
    """Return ``'always'``, ``'never'`` or ``''`` from :data:`ENV`."""
    v = os.environ.get(ENV, '').strip().lower()
    return v if v in ('always', 'never') else ''


class Progress:
    """
    Report ``done`` of ``total`` units of one task on stderr.

    Parameters
    ----------
    what : str
        What is being done (``'simulate'``, ``'estimate: sensitivities'``).
    total : int or None
        Units in all (None or 0: not known ahead).
    unit : str
        Name of a unit (``'samples'``).
    enabled : bool
        False: report nothing (``--quiet``).
    stream : file
        Where to report (default stderr).
    delay : float
        Seconds before anything is shown.
    every : float
        Seconds between lines when ``stream`` is not a terminal.

    """

    def __init__(self, what: str, total: int, unit: str = 'it', enabled: bool = True,
                 stream: TextIO | None = None, delay: float = 2.0, every: float = 10.0
                 ) -> None:
        self.what, self.total, self.unit = what, int(total or 0), unit
        self.stream = stream or sys.stderr
        force = _forced()
        self.enabled = enabled and force != 'never'
        if force == 'always':
            delay, every = 0.0, 0.0
        self.delay, self.every = delay, every
        self.t0 = time.monotonic()
        self._last_line = self.t0
        self._done = 0
        self._bar = None
        self._tty = (self.enabled and force != 'always' and hasattr(self.stream, 'isatty')
                     and self.stream.isatty())
        if self._tty:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total or None, desc=what, unit=unit, delay=delay,
                             file=self.stream, leave=False, dynamic_ncols=True,
                             unit_scale=self.total >= 10000)

    def update(self, done: int) -> None:
        """Set the units done so far."""
        done = int(done)
        if not self.enabled or done <= self._done:
            return
        if self._bar is not None:
            self._bar.update(done - self._done)
        else:
            now = time.monotonic()
            if now - self.t0 >= self.delay and now - self._last_line >= self.every:
                self._last_line = now
                rate = done / max(now - self.t0, 1e-9)
                if self.total:
                    pct = 100.0 * done / self.total
                    text = f'{done:,}/{self.total:,} {self.unit} ({pct:.0f} %, '
                else:
                    text = f'{done:,} {self.unit} ('
                self.stream.write(f'{self.what}: {text}{rate:,.0f} {self.unit}/s)\n')
                self.stream.flush()
        self._done = done

    def callback(self) -> Callable[[int, int], None]:
        """Return a ``progress(done, total)`` function for the core."""
        return lambda done, total: self.update(done)

    def close(self) -> None:
        """Remove the bar (the command prints its own summary)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> 'Progress':
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Stages:
    """
    Progress of work in stages: a :class:`Progress` per stage, opened at its first report.

    Call it as the core's ``progress(stage, done, total)``; a new stage closes the previous one.

    Parameters
    ----------
    command : str
        Prefix of every stage's name (``'estimate'``).
    units : dict, optional
        Unit name per stage (default ``'it'``).
    enabled : bool
        False: report nothing.
    stream : file
        Where to report (default stderr).
    delay : float
        Seconds before anything is shown (counted from the start of each stage).

    """

    def __init__(self, command: str, units: dict[str, str] | None = None,
                 enabled: bool = True, stream: TextIO | None = None,
                 delay: float = 2.0) -> None:
        self.command, self.units = command, dict(units or {})
        self.enabled, self.stream, self.delay = enabled, stream, delay
        self._stage: str | None = None
        self._bar: Progress | None = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        """Report ``done`` of ``total`` (0: not known) in ``stage``."""
        if stage != self._stage:
            self.close()
            self._stage = stage
            self._bar = Progress(f'{self.command}: {stage}', total, self.units.get(stage, 'it'),
                                 enabled=self.enabled, stream=self.stream, delay=self.delay)
        self._bar.update(done)

    def close(self) -> None:
        """Remove the current stage's bar."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        self._stage = None

    def __enter__(self) -> 'Stages':
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
