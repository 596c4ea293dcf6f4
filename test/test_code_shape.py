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

"""Short functions: in every module of the package, none is 80 lines or longer, none above 20."""

import ast
from pathlib import Path

import pytest
from radon.complexity import cc_visit

REPO = Path(__file__).resolve().parents[1]
ROOT = REPO / 'modelerr_ros'

MAX_LINES = 79        # a function's lines, from its ``def`` to its last line (docstring too)
MAX_COMPLEXITY = 20   # radon's cyclomatic complexity (``radon cc``)

# every module of the package (modelerr_ros and msg_adapters), found on disk: a new one is held
# to the same limits
CONFORMING = tuple(sorted(str(p.relative_to(REPO)) for p in (
    *ROOT.rglob('*.py'), *(REPO / 'msg_adapters').rglob('*.py'))))


def function_lengths(path: Path) -> list[tuple[str, int, int]]:
    """Return (name, first line, lines) of every function and method in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    return [(n.name, n.lineno, n.end_lineno - n.lineno + 1) for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


@pytest.mark.parametrize('module', CONFORMING, ids=CONFORMING)
def test_no_function_is_long(module):
    long = [f'{name} (line {line}): {n} lines' for name, line, n in function_lengths(REPO / module)
            if n > MAX_LINES]
    assert not long, f'{module}: split ' + '; '.join(long)


@pytest.mark.parametrize('module', CONFORMING, ids=CONFORMING)
def test_no_function_is_complex(module):
    blocks = cc_visit((REPO / module).read_text())
    bad = [f'{b.fullname} (line {b.lineno}): {b.complexity}' for b in blocks
           if b.complexity > MAX_COMPLEXITY]
    assert not bad, f'{module}: simplify ' + '; '.join(bad)


def test_the_length_count_sees_every_line_of_a_function(tmp_path):
    src = tmp_path / 'm.py'
    src.write_text('def f():\n    """Doc."""\n    return 1\n\n\nclass C:\n    def g(self):\n'
                   '        x = 1\n        return x\n')
    assert sorted(function_lengths(src)) == [('f', 1, 3), ('g', 7, 3)]
