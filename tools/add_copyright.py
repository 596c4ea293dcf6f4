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
Add the Apache-2.0 copyright header to source files that lack it (after any shebang).

Usage: ``python tools/add_copyright.py FILE...``
"""

from pathlib import Path
import sys

HEADER = (Path(__file__).read_text().split('\n\n', 1)[0] + '\n').replace('2026', '{year}')


def add_header(path: Path, year: int = 2026) -> bool:
    """Prepend the header to ``path``; return False when it already has one."""
    text = path.read_text()
    shebang = ''
    if text.startswith('#!'):
        shebang, text = text.split('\n', 1)
        shebang += '\n'
    if text.startswith('# Copyright '):
        return False
    path.write_text(shebang + HEADER.format(year=year) + ('\n' if text.strip() else '') + text)
    return True


if __name__ == '__main__':
    for name in sys.argv[1:]:
        if add_header(Path(name)):
            print(f'added: {name}')
