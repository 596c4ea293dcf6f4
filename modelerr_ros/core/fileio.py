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
Bounded reading and atomic writing of the package's files.

Input files (model and params YAML, estimate JSON) are read with a size limit, as strict UTF-8
(a byte-order mark is accepted), and YAML without aliases and with bounded nesting, so a small
hostile file cannot cost unbounded time or memory. Outputs are written to a temporary file in
the same folder and renamed over the target, so a failure never leaves a partial file; they get
the permissions of the umask (as ``open`` gives), not ``mkstemp``'s 0600. An output that is a
FIFO or a character device (``/dev/null``, ``/dev/stdout`` on a pipe) is written to directly,
never renamed over; a block device, a socket or a folder is refused.
"""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path
import re
import stat
import tempfile
from typing import Any, Iterator

from .errors import ModelerrError

MAX_TEXT_BYTES = 16 * 2 ** 20   # model, params and estimate files
MAX_YAML_DEPTH = 32             # nesting of sequences and mappings
MAX_YAML_NODES = 4_000_000      # scalars, sequences and mappings in one document
EXCERPT = 200                   # characters of a value or file excerpt quoted in a message


def short(value: Any, limit: int = EXCERPT) -> str:
    """Return ``repr(value)`` cut to about ``limit`` characters (for error messages)."""
    text = repr(value)
    if len(text) <= limit:
        return text
    return f'{text[:limit - 20]}...({len(text)} chars)'


def not_a_file(path: str | Path) -> str | None:
    """
    Say why ``path`` cannot be read as an input file, or None when it is a regular file.

    'does not exist', 'is a folder, not a file', 'is a FIFO, not a regular file', ...
    """
    if not os.path.lexists(path):
        return 'does not exist'
    if not os.path.exists(path):
        return 'is a broken symbolic link'
    kind = special_kind(path)
    if kind is None:
        return None
    if kind == 'a folder':
        return 'is a folder, not a file'
    return f'is {kind}, not a regular file: save its content to a file and give that'


def read_text(path: str | Path, what: str, error: type[ModelerrError],
              limit: int = MAX_TEXT_BYTES) -> str:
    """
    Return the text of a UTF-8 file of at most ``limit`` bytes (a leading BOM is dropped).

    Raises
    ------
    error
        Missing or unreadable file, a file over the limit, bytes that are not UTF-8.

    """
    p = Path(path)
    why = not_a_file(p)
    if why is not None:
        raise error(f'{what} {short(str(p))} {why}')
    size = p.stat().st_size
    if size > limit:
        raise error(f'{what} {short(str(p))} is {size / 2 ** 20:.1f} MB, over the '
                    f'{limit / 2 ** 20:.0f} MB limit for {what}s')
    data = p.read_bytes()
    try:
        return data.decode('utf-8-sig')
    except UnicodeDecodeError as exc:
        line = data.count(b'\n', 0, exc.start) + 1
        raise error(f'{what} {short(str(p))} is not UTF-8 text (byte 0x{data[exc.start]:02x} '
                    f'on line {line}); save it as UTF-8') from None


#: plain scalars YAML 1.1 reads as numbers that are no plain decimal (octal 0100 = 64, 1_000,
#: base 60 1:00 = 60, 0x10, 0b10): refused, as in CSV cells
_ODD_NUMBER = re.compile(r'^[-+]?(0[0-9]+|0[xXbBoO][0-9a-fA-F_]+|[0-9][0-9_]*(:[0-5]?[0-9])+'
                         r'(\.[0-9_]*)?|[0-9.][0-9_.]*_[0-9_.]*([eE][-+]?[0-9]+)?)$')


def odd_number(text: str) -> bool:
    """Tell whether YAML 1.1 reads ``text`` as a number that is no plain decimal (0x10, 1_5)."""
    return bool(_ODD_NUMBER.match(text.strip()))


def _check_number_text(text: str, line: int, source: str, error: type[ModelerrError]) -> None:
    """Refuse a plain scalar that YAML 1.1 would read as a number other than a decimal."""
    if _ODD_NUMBER.match(text):
        raise error(f'{source}: {text!r} on line {line} is not a plain decimal number (YAML 1.1 '
                    'reads leading zeros as octal, drops underscores and reads a:b as base '
                    '60); write it as a decimal, e.g. 100 or -0.0202, or quote it if it is '
                    'text')


def load_yaml(text: str, source: str, error: type[ModelerrError]) -> Any:
    """
    Parse one YAML document with the safe loader, refusing aliases and deep nesting.

    The events are checked first (libyaml's parser when available, no recursion), so an alias
    bomb or a deeply nested file is refused before anything is built.
    """
    import yaml  # local: the core imports only numpy and scipy until a YAML file is read

    base = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)

    class loader_cls(base):  # type: ignore[misc, valid-type]  # noqa: N801
        """The safe loader, refusing a key given twice in one mapping (the last would win)."""

        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    line = seen.get(key)
                except TypeError:         # an unhashable key: the base class says so
                    continue
                if line is not None:
                    raise error(f'{source}: key {short(key)} appears twice in one mapping '
                                f'(lines {line + 1} and {key_node.start_mark.line + 1}); keep '
                                'one')
                seen[key] = key_node.start_mark.line
            return super().construct_mapping(node, deep=deep)

    depth = nodes = 0
    try:
        for ev in yaml.parse(text, Loader=loader_cls):
            if isinstance(ev, yaml.AliasEvent) or getattr(ev, 'anchor', None):
                mark = ev.start_mark
                raise error(f'{source}: YAML anchors and aliases (&name, *name, <<) are not '
                            f'allowed (line {mark.line + 1}); write the values out')
            if isinstance(ev, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
                depth += 1
                if depth > MAX_YAML_DEPTH:
                    raise error(f'{source}: nested deeper than {MAX_YAML_DEPTH} levels (line '
                                f'{ev.start_mark.line + 1})')
            elif isinstance(ev, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
                depth -= 1
            if isinstance(ev, yaml.ScalarEvent) and not ev.style:
                _check_number_text(ev.value, ev.start_mark.line + 1, source, error)
            if isinstance(ev, yaml.NodeEvent):
                nodes += 1
                if nodes > MAX_YAML_NODES:
                    raise error(f'{source}: more than {MAX_YAML_NODES} YAML values')
        return yaml.load(text, Loader=loader_cls)  # noqa: S506 - a safe loader
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        problem = getattr(exc, 'problem', None) or type(exc).__name__
        raise error(f'{source} is not valid YAML{where} ({str(problem)[:80]})') from None
    except RecursionError:
        raise error(f'{source}: nested too deeply') from None


_YAML11_FLOAT = re.compile(r'^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$')


def number_hint(value: Any) -> str:
    """
    Return why a YAML value that reads as a number to a person is text, or ''.

    YAML 1.1 (PyYAML) takes ``2e-1`` and ``1e400`` for strings: only an exponent with a point
    in the mantissa (``2.0e-1``) is a float there.
    """
    if isinstance(value, str) and _YAML11_FLOAT.match(value.strip()):
        return (f' (YAML reads {value.strip()[:20]} as text: write the mantissa with a point, '
                'e.g. 2.0e-1)')
    return ''


class DuplicateKeyError(ValueError):
    """A JSON object names a key twice (see :func:`unique_pairs`)."""


def unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """
    Build a JSON object, refusing a key given twice (``object_pairs_hook`` of ``json.loads``).

    Raises
    ------
    DuplicateKeyError
        Naming the key (and the object's ``name``, when it has one).

    """
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            names = [v for k, v in pairs if k == 'name' and isinstance(v, str)]
            where = f' (the object named {short(names[0])})' if names else ''
            raise DuplicateKeyError(f'key {short(key)} appears twice in one object{where}; '
                                    'keep one')
        out[key] = value
    return out


def _mode() -> int:
    """Return ``0o666`` minus the process umask (read without changing it on Linux)."""
    try:
        with open('/proc/self/status') as fh:
            for line in fh:
                if line.startswith('Umask:'):
                    return 0o666 & ~int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def _mkstemp(p: Path, tag: str) -> tuple[int, str]:
    """Create the temporary file beside ``p``; an error names ``p``, not the temporary."""
    try:
        return tempfile.mkstemp(prefix=f'.{p.name}.', suffix=f'.{tag}', dir=str(p.parent))
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(p)) from None


DIRECT_KINDS = ('a FIFO', 'a character device')   # outputs written to in place


def special_kind(path: str | Path) -> str | None:
    """
    Return what an existing ``path`` is when it is not a regular file (links followed).

    None for a regular file or nothing there; else ``'a folder'``, ``'a FIFO'``,
    ``'a character device'``, ``'a block device'``, ``'a socket'``.
    """
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return None
    if stat.S_ISREG(mode):
        return None
    for test, kind in ((stat.S_ISDIR, 'a folder'), (stat.S_ISFIFO, 'a FIFO'),
                       (stat.S_ISCHR, 'a character device'), (stat.S_ISBLK, 'a block device'),
                       (stat.S_ISSOCK, 'a socket')):
        if test(mode):
            return kind
    return 'a special file'


def parent_not_folder(path: str | Path) -> Path | None:
    """Return the nearest existing ancestor of ``path`` when it is not a folder (else None)."""
    for anc in Path(path).parents:
        if os.path.lexists(anc):
            return None if anc.is_dir() else anc
    return None


def link_target(path: str | Path) -> Path:
    """
    Return the file a symbolic link points to (``path`` itself when it is not a link).

    An output given as a link is renamed over the link's target, so the link stays a link
    (``-o /dev/stdout`` redirected to a file, a link into a shared folder).
    """
    p = Path(path)
    return Path(os.path.realpath(p)) if p.is_symlink() else p


def _make_parent(p: Path) -> None:
    """Create the folder of ``p``; an ancestor that is a file is named as such."""
    bad = parent_not_folder(p)
    if bad is not None:
        raise NotADirectoryError(errno.ENOTDIR, 'is a file, not a folder (in the output path '
                                 f'{short(str(p))})', str(bad))
    p.parent.mkdir(parents=True, exist_ok=True)


@contextlib.contextmanager
def atomic_file(path: str | Path, binary: bool = False) -> Iterator[Any]:
    """
    Open a temporary file beside ``path`` for writing; on success rename it over ``path``.

    On any error (or interrupt) the temporary file is removed and ``path`` is untouched. The
    file gets the umask's permissions. A FIFO or a character device is written to directly
    (nothing to rename over it); a folder, block device or socket raises an ``OSError``; a
    symbolic link's target is written (the link stays).
    """
    p = Path(path)
    kind = special_kind(p)
    if kind in DIRECT_KINDS:
        with open(p, 'wb') if binary else open(p, 'w', newline='') as fh:
            yield fh
            fh.flush()
        return
    if kind is not None:
        raise OSError(errno.EISDIR if kind == 'a folder' else errno.EINVAL,
                      f'is {kind}, not a file to write', str(p))
    p = link_target(p)
    _make_parent(p)
    fd, tmp = _mkstemp(p, 'tmp')
    try:
        os.fchmod(fd, _mode())
        with os.fdopen(fd, 'wb') if binary else os.fdopen(fd, 'w', newline='') as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def temp_sibling(path: str | Path, tag: str = 'tmp') -> Path:
    """Return a new, unused hidden path beside ``path`` (to stage a write; nothing is made)."""
    p = Path(path)
    fd, tmp = _mkstemp(p, tag)
    os.close(fd)
    os.unlink(tmp)
    return Path(tmp)
