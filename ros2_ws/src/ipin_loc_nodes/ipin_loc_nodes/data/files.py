"""Writing outputs safely: never over an input, never half a file, never two outputs in one.

Every output of ipin-loc (EST.csv, MCAP recordings and conversions, model bundles) is written
to a temporary name beside it and renamed into place once complete (`atomic_output`,
`atomic_directory`), so an interrupted run leaves the previous file (or none), never a torn
one. `check_outputs` runs before anything is written: an output that is one of the inputs, a
folder, or the output of two inputs at once is an OutputError naming them.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO

_UMASK = os.umask(0)  # read once (setting it is process-wide): new files get the usual mode
os.umask(_UMASK)


class OutputError(ValueError):
    """An output that would overwrite an input or another output, or cannot be a file."""


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


def check_outputs(inputs: Iterable[str | Path], outputs: Sequence[str | Path],
                  owners: Sequence[object] | None = None) -> None:
    """OutputError unless every output is a distinct file that is none of the inputs;
    owners[i] (default the output itself) names what outputs[i] is written for."""
    inputs = [Path(p) for p in inputs]
    outputs = [Path(p) for p in outputs]
    owners = list(owners) if owners is not None else list(outputs)
    for i, out in enumerate(outputs):
        if out.is_dir():
            raise OutputError(f'output {out} is a folder: give a file name')
        for inp in inputs:
            if _same(out, inp):
                raise OutputError(f'output {out} is the input {inp}: it would be overwritten')
        for j in range(i):
            if _same(out, outputs[j]):
                raise OutputError(f'{owners[j]} and {owners[i]} would both be written to '
                                  f'{out}')


def _temporary_beside(path: Path, directory: bool = False) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    prefix = f'.{path.name}.'
    if directory:
        name = tempfile.mkdtemp(prefix=prefix, suffix='.part', dir=path.parent)
        os.chmod(name, 0o777 & ~_UMASK)  # mkdtemp makes it 0700
        return Path(name)
    fd, name = tempfile.mkstemp(prefix=prefix, suffix='.part', dir=path.parent)
    os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes it 0600
    os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_output(path: str | Path, mode: str = 'wb', **open_kwargs) -> Iterator[IO]:
    """A stream to write `path`: a temporary file beside it, renamed over `path` when the
    block ends without an exception (and removed when it raises)."""
    path = Path(path)
    tmp = _temporary_beside(path)
    try:
        with open(tmp, mode, **open_kwargs) as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


class AtomicFile:
    """A file written over time (a recording): open at a temporary name, `commit()` renames
    it into place, `discard()` removes it."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.tmp = _temporary_beside(self.path)
        self.stream = open(self.tmp, 'wb')

    def commit(self) -> None:
        self.stream.flush()
        os.fsync(self.stream.fileno())
        self.stream.close()
        os.replace(self.tmp, self.path)

    def discard(self) -> None:
        self.stream.close()
        self.tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_directory(path: str | Path) -> Iterator[Path]:
    """A new directory to fill for `path`, swapped in when the block ends without an
    exception: the old directory (if any) is moved aside, the new one renamed to `path`, the
    old one removed; on an exception the new one is removed and `path` stays as it was."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f'output {path} exists and is not a folder')
    new = _temporary_beside(path, directory=True)
    try:
        yield new
    except BaseException:
        shutil.rmtree(new, ignore_errors=True)
        raise
    old = None
    if path.exists():
        old = _temporary_beside(path.with_name(path.name + '.old'), directory=True)
        os.replace(path, old)  # onto the empty directory just made
    os.replace(new, path)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
