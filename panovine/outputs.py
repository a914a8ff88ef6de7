"""Outputs that are never half-written, and output paths checked before the work that fills them.

    check_output(path, suffixes=(".mp4", ".gif"))       # before a long job: one clear OutputError now
    with staged(path) as partial:                       # a file or a directory
        write_everything_to(partial)
    # `path` appears, complete, only when the block ends without an exception; an interrupted or failed
    # job leaves nothing behind (the partial output is removed).
    staging = Staging(path)                             # the same, where no one block spans the writing:
    ...; staging.commit()  (or staging.discard())

The partial output lives beside the final one (same file system, so the final rename is atomic) under a
hidden name, `.NAME.partial-XXXX`. Replacing an existing output swaps it in one rename for a file; a
directory is moved aside first and removed once the new one is in place.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from panovine.errors import UsageError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


class OutputError(UsageError):
    """An output path that cannot be written: the message names the path and why."""


def check_output(path: str | Path, suffixes: Sequence[str] = (), directory: bool = False, overwrite: bool = True,
                 parents: bool = False) -> Path:
    """Fail now, with one line, if `path` cannot become the output: its folder is missing or not
    writable, it has the wrong kind (a folder where a file is wanted, or the reverse), the wrong
    suffix (case-insensitive, when `suffixes` are given), or it exists and `overwrite` is False.
    With `parents`, missing folders are fine where the nearest existing one takes new entries (the
    writer makes them: `path.parent.mkdir(parents=True)`)."""
    path = Path(path)
    if suffixes and path.suffix.lower() not in {s.lower() for s in suffixes}:
        raise OutputError(f"{path}: expected a {' or '.join(suffixes)} file name")
    if path.exists():
        if not overwrite:
            raise OutputError(f"{path}: already exists (remove it or choose another name)")
        if path.is_dir() != directory:
            raise OutputError(f"{path}: is {'a file' if directory else 'a directory'}; expected {'a directory' if directory else 'a file'}")
    parent = path.parent if str(path.parent) else Path(".")
    while parents and not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{path}: the folder {parent} does not exist" if not parent.exists() else
                          f"{path}: {parent} is not a folder")
    try:  # the one reliable test (permissions, read-only mounts, /proc, root): make a file there
        handle, probe = tempfile.mkstemp(prefix=f".{path.name}.probe-", dir=parent)
    except OSError as err:
        raise OutputError(f"{path}: the folder {parent} is not writable ({err.strerror})") from None
    os.close(handle)
    os.unlink(probe)
    return path


class Staging:
    """One output being written under its partial name, for writers that outlive a `with` block (a
    video listener of the control loop): `commit()` renames it into place, `discard()` removes it."""

    def __init__(self, path: str | Path, directory: bool = False, replace: bool = True):
        self.path, self.directory, self.replace = Path(path), directory, replace
        parent = self.path.parent if str(self.path.parent) else Path(".")
        if directory:
            self.partial = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.partial-", dir=parent))
        else:
            handle, name = tempfile.mkstemp(prefix=f".{self.path.name}.partial-", suffix=self.path.suffix, dir=parent)
            os.close(handle)
            self.partial = Path(name)
        # tempfile makes private (0600/0700) entries; the output gets the permissions a plain write would.
        self.partial.chmod((0o777 if directory else 0o666) & ~_umask())

    def commit(self) -> Path:
        """Put the output in place (the partial is removed if that fails)."""
        path, partial = self.path, self.partial
        try:
            if not self.replace:
                _place_new(partial, path, self.directory)
            elif self.directory and path.exists():
                aside = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=partial.parent))
                os.replace(path, aside / path.name)
                os.replace(partial, path)
                shutil.rmtree(aside, ignore_errors=True)
            else:
                os.replace(partial, path)
        except BaseException:
            self.discard()
            raise
        return path

    def discard(self) -> None:
        if self.partial.is_dir():
            shutil.rmtree(self.partial, ignore_errors=True)
        else:
            self.partial.unlink(missing_ok=True)


@contextlib.contextmanager
def staged(path: str | Path, directory: bool = False, replace: bool = True) -> Iterator[Path]:
    """Yield a partial path to write `path` under; rename it into place when the block succeeds,
    remove it when the block raises (KeyboardInterrupt included). A file is created empty for the
    block to overwrite; a directory is created empty. With `replace` False an output that appeared
    meanwhile is kept (FileExistsError; an empty directory is no output and is replaced)."""
    staging = Staging(path, directory, replace)
    try:
        yield staging.partial
    except BaseException:
        staging.discard()
        raise
    staging.commit()


def _place_new(partial: Path, path: Path, directory: bool) -> None:
    """Move `partial` to `path` only where nothing is (atomic: no check-then-rename race)."""
    if directory:
        try:
            os.rename(partial, path)  # onto an empty directory only; a non-empty one refuses
        except OSError as err:
            if path.exists():
                raise FileExistsError(f"{path}: already exists") from err
            raise
    else:
        os.link(partial, path)  # FileExistsError if something is there
        partial.unlink()
