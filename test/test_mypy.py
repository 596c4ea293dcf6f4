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

"""The core's type hints hold: mypy (setup.cfg's [mypy] section) finds no error in it."""

from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / 'modelerr_ros' / 'core'

# modules not yet checked (none: every core module is)
PENDING: tuple[str, ...] = ()


@pytest.mark.slow   # about 20 s: mypy checks the core without a cache
def test_core_is_mypy_clean():
    files = sorted(str(p.relative_to(ROOT)) for p in CORE.glob('*.py') if p.name not in PENDING)
    # the pending modules are still read for the types of what they export, not reported on
    out = subprocess.run(
        [sys.executable, '-m', 'mypy', '--config-file', str(ROOT / 'setup.cfg'),
         '--no-incremental', '--follow-imports=silent', *files],
        cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
