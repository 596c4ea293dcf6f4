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
Every source file carries the Apache-2.0 header that ament_copyright expects.

ament_copyright is not on PyPI, so this checks the same header text (its ``apache2`` license
template, the copyright line first) on the files that the package ships and tests.
"""

from pathlib import Path
import re

import pytest

REPO = Path(__file__).resolve().parents[1]
HEADER = """\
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
COPYRIGHT = re.compile(r'# Copyright 20\d\d(-20\d\d)? modelerr_ros developers\n')
SOURCES = sorted(
    [p for d in ('modelerr_ros', 'msg_adapters', 'test', 'benchmarks', 'launch', 'tools')
     for p in (REPO / d).rglob('*.py')] + [REPO / 'setup.py']
    + sorted((REPO / 'scripts').iterdir()))


def header_problem(path: Path) -> str | None:
    text = path.read_text()
    if text.startswith('#!'):
        text = text.split('\n', 1)[1]
    m = COPYRIGHT.match(text)
    if not m:
        return 'no "# Copyright YEAR modelerr_ros developers" first line'
    if not text[m.end():].startswith(HEADER):
        return 'the Apache-2.0 license header does not follow the copyright line'
    return None


@pytest.mark.copyright
@pytest.mark.linter
def test_copyright_headers():
    bad = {str(p.relative_to(REPO)): why for p in SOURCES if (why := header_problem(p))}
    assert not bad, f'{len(bad)} files without the header (add it: tools/add_copyright.py)'


def test_license_file_is_apache2():
    text = (REPO / 'LICENSE').read_text()
    assert 'Apache License' in text and 'Version 2.0, January 2004' in text
    assert '<license>Apache-2.0</license>' in (REPO / 'package.xml').read_text()
