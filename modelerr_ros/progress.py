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
The core never prints: it takes a plain callback ``progress(done, total)`` and the command
line passes :meth:`Progress.callback`.
"""

from __future__ import annotations

import sys
import time
from typing import Callable, TextIO


class Progress:
    """
    Report ``done`` of ``total`` units of one task on stderr.

    Parameters
    ----------
    what : str
        What is being done (``'simulate'``, ``'estimate: sensitivities'``).
    total : int
        Units in all.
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
        self.what, self.total, self.unit = what, int(total), unit
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.delay, self.every = delay, every
        self.t0 = time.monotonic()
        self._last_line = self.t0
        self._done = 0
        self._bar = None
        self._tty = enabled and hasattr(self.stream, 'isatty') and self.stream.isatty()
        if self._tty:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=what, unit=unit, delay=delay,
                             file=self.stream, leave=False, dynamic_ncols=True,
                             unit_scale=True)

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
                pct = 100.0 * done / self.total if self.total else 100.0
                rate = done / max(now - self.t0, 1e-9)
                self.stream.write(f'{self.what}: {done:,}/{self.total:,} {self.unit} '
                                  f'({pct:.0f} %, {rate:,.0f} {self.unit}/s)\n')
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
