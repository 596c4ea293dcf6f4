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
docs/architecture.md names the code as it is.

Read without importing anything (the nodes need rclpy): every module of the layer table is a
file and every module of the package is in the table; every ``module.name`` the data path and
the estimate loop name (``core/solver.run_estimate``, ``ingest.TopicRouter.feed``, ...) is a
function, class or method defined in that module; the core's imports at the top of its files
are the core's own, numpy, scipy and the standard library.
"""

import ast
from pathlib import Path
import re
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]
DOC = (REPO / 'docs' / 'architecture.md').read_text()
PKG = REPO / 'modelerr_ros'


def _layer_table() -> str:
    return DOC[DOC.index('| layer |'):DOC.index('Two rules keep')]


def _split(ref: str) -> tuple[Path | None, list[str]]:
    """Return the file of the longest module prefix of ``ref`` and the names after it."""
    parts = ref.replace('/', '.').split('.')
    for k in range(len(parts), 0, -1):
        for root in (PKG, REPO):
            f = root.joinpath(*parts[:k]).with_suffix('.py')
            if f.is_file():
                return f, parts[k:]
    return None, parts


def _classes() -> dict[str, ast.ClassDef]:
    """Return every class of the package (and msg_adapters) by name."""
    out = {}
    for f in list(PKG.rglob('*.py')) + list((REPO / 'msg_adapters').glob('*.py')):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ClassDef):
                out.setdefault(node.name, node)
    return out


def _members(node: ast.AST) -> dict[str, ast.AST]:
    """Return the functions, classes and annotated or assigned names directly in ``node``."""
    out: dict[str, ast.AST] = {}
    for n in getattr(node, 'body', []):
        if isinstance(n, (ast.FunctionDef, ast.ClassDef)):
            out[n.name] = n
        elif isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name):
            out[n.target.id] = n
        elif isinstance(n, ast.Assign):
            out.update({t.id: n for t in n.targets if isinstance(t, ast.Name)})
    return out


CLASSES = _classes()
ALIASES = {'source': 'RecordSource'}      # the loop's record source, as the doc calls it
SETTINGS = {'correction.tol'}             # model-file keys, not code


def _references() -> list[str]:
    """Return the dotted code names in the data path (backticked, before any call)."""
    text = DOC[DOC.index('## The data path'):]
    out = []
    for token in re.findall(r'`([^`]+)`', text):
        head = token.split('(')[0]
        if '<' in head or '.' not in head or head.endswith(('.py', '.md', '.json', '.npz')):
            continue
        if re.fullmatch(r'[A-Za-z_][\w/]*(\.[A-Za-z_]\w*)+', head):
            out.append(head)
    return sorted(set(out))


def test_every_module_in_the_layer_table_exists_and_every_module_is_there():
    table = _layer_table()
    named = set(re.findall(r'`([\w/.]+)`', table))
    core = {f.stem for f in (PKG / 'core').glob('*.py') if f.stem != '__init__'}
    for stem in core:
        assert f'`{stem}`' in table, f'core module {stem} is not in the layer table'
    for f in list(PKG.glob('*.py')) + list((PKG / 'nodes').glob('*.py')) + list(
            (PKG / 'examples').glob('*.py')) + list((REPO / 'msg_adapters').glob('*.py')):
        if f.stem == '__init__':
            continue
        assert f'{f.name}`' in table or f'`{f.stem}`' in table, (
            f'{f.relative_to(REPO)} is not in the layer table')
    for name in named:
        if name.endswith('.py'):
            assert (REPO / name).is_file() or (PKG / name).is_file() or (
                PKG / 'nodes' / name).is_file(), f'{name} in the layer table does not exist'


REFS = _references()


def test_the_data_path_names_code():
    assert len(REFS) > 40, 'the data path names the functions it runs'
    for must in ('core/solver.run_estimate', 'core/solver.MemorySource',
                 'core/stream.SampleSource', 'fleet._DaskSource', 'core/lp.generate'):
        assert must in REFS


@pytest.mark.parametrize('ref', REFS, ids=REFS)
def test_a_name_in_the_data_path_is_defined_where_it_says(ref):
    if ref in SETTINGS:
        return
    path, names = _split(ref)
    if path is not None:
        node: ast.AST = ast.parse(path.read_text())
        where = str(path.relative_to(REPO))
    else:
        cls = ALIASES.get(names[0], names[0])
        assert cls in CLASSES, f'{ref}: neither a module nor a class of the package'
        node, names, where = CLASSES[cls], names[1:], f'class {cls}'
    for name in names:
        members = _members(node)
        assert name in members, f'{ref}: {name!r} is not defined in {where}'
        node, where = members[name], name


def test_the_core_imports_only_the_core_numpy_scipy_and_the_standard_library():
    allowed = {'numpy', 'scipy', '__future__'} | set(sys.stdlib_module_names)
    for f in (PKG / 'core').glob('*.py'):
        for node in ast.parse(f.read_text()).body:
            if isinstance(node, ast.Import):
                tops = [a.name.split('.')[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level == 1:
                    continue            # the core's own modules
                assert node.level == 0, f'{f.name}: imports from outside the core'
                tops = [node.module.split('.')[0]]
            else:
                continue
            for top in tops:
                assert top in allowed, f'{f.name} imports {top} at the top of the file'
