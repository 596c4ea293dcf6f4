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
The README's first-result commands, executed: their stated output must appear in the real one.

Each ```bash block preceded by ``<!-- readme-test -->`` runs in one temporary folder
(with ``config`` and ``.venv/bin/modelerr`` pointing at this checkout and its interpreter's
``modelerr``); the ```text block after it, marked ``<!-- readme-output -->``, lists lines that
must each appear in that block's stdout + stderr (whitespace-normalised, so column padding is
free; the README leaves timings out). The blocks write files of different names and run side by
side.
"""

from pathlib import Path
import re
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / 'README.md'
BLOCK = re.compile(r'<!-- readme-(test|output) -->\s*\n```(\w+)\n(.*?)\n```', re.S)


def readme_steps(text):
    """Return ``(commands, expected_lines)`` for every marked command block, in order."""
    steps = []
    for kind, lang, body in BLOCK.findall(text):
        if kind == 'test':
            assert lang == 'bash', f'a readme-test block must be ```bash, found ```{lang}'
            steps.append((body, []))
        else:
            assert steps, 'a readme-output block must follow a readme-test block'
            steps[-1][1].extend(line for line in body.splitlines() if line.strip())
    return steps


def normalise(line):
    """Collapse runs of whitespace, so the column padding of tables does not matter."""
    return ' '.join(line.split())


def test_readme_has_marked_blocks_with_expected_output():
    """Check the README marks its first-result blocks and states their output."""
    steps = readme_steps(README.read_text(encoding='utf-8'))
    assert len(steps) >= 2, 'the README should mark its clean and noisy first-result blocks'
    for commands, expected in steps:
        assert '.venv/bin/modelerr' in commands
        assert expected, f'no expected output stated for:\n{commands}'


def test_parser_pairs_blocks():
    """Check only marked blocks are taken, each output block with its command block."""
    text = ('<!-- readme-test -->\n```bash\necho a\n```\n\ntext\n\n'
            '<!-- readme-output -->\n```text\na\n\nb\n```\n'
            '```bash\necho unmarked\n```\n')
    assert readme_steps(text) == [('echo a', ['a', 'b'])]


@pytest.mark.slow   # 18 simulate/estimate/validate runs of 500 s flights
def test_readme_first_result_commands(tmp_path):
    """Run the README's first-result commands and find their stated output lines."""
    modelerr = Path(sys.executable).with_name('modelerr')
    assert modelerr.exists(), f'{modelerr} not found: install the package into this interpreter'
    (tmp_path / 'config').symlink_to(REPO / 'config', target_is_directory=True)
    (tmp_path / '.venv' / 'bin').mkdir(parents=True)
    (tmp_path / '.venv' / 'bin' / 'modelerr').symlink_to(modelerr)
    steps = readme_steps(README.read_text(encoding='utf-8'))
    # the blocks write files of their own names, so they run side by side (half the wall time)
    runs = [subprocess.Popen(['bash', '-e', '-o', 'pipefail', '-c', commands], cwd=tmp_path,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            for commands, _ in steps]
    for (commands, expected), run in zip(steps, runs):
        out, _ = run.communicate(timeout=600)
        assert run.returncode == 0, f'README commands failed:\n{commands}\n---\n{out}'
        got = {normalise(line) for line in out.splitlines()}
        missing = [line for line in expected if normalise(line) not in got]
        assert not missing, ('README output not found in the real output:\n' +
                             '\n'.join(missing) + '\n--- real output:\n' + out)
