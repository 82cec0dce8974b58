"""Where commands write: checked before any work, so that a bad path is one line, not a traceback.

`output_dir` is for options that name a directory (``run --out``, ``sweep --out``,
``plot -o``), `output_file` for one that names a file (``sweep -o FIG.png``), and
`refuse_existing` keeps a command from replacing files of an earlier run unless it was told to
(``--overwrite``). They raise `OutputPathError` (exit code 2 on the command line) with a message
that names the option, the path and what is in the way.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

from .errors import OrchestratorError

__all__ = ["OutputPathError", "output_dir", "output_file", "refuse_existing"]


class OutputPathError(OrchestratorError):
    """An output path cannot be used: a file where a directory is expected (or the reverse), or
    an existing file that is not to be replaced. Bad input: exit code 2."""


def _blocker(path: Path) -> Path | None:
    """The nearest existing one of ``path`` and its parents when it is not a directory."""
    for p in (path, *path.parents):
        if p.is_symlink() and not p.exists():
            return p  # a dangling link: nothing can be made below it
        if p.exists():
            return None if p.is_dir() else p
    return None


def output_dir(path: str | Path, option: str = "--out", what: str = "the output",
               create: bool = False) -> Path:
    """``path`` as a directory to write ``what`` into (made, parents too, with ``create``).

    Refused: ``path`` is a file, or one of its parents is.
    """
    p = Path(path)
    b = _blocker(p)
    if b is not None:
        if b == p:
            raise OutputPathError(f"{option} {p}: is a file, not a directory; expected a directory "
                                  f"for {what}")
        raise OutputPathError(f"{option} {p}: {b} is a file, not a directory; expected a "
                              f"directory for {what}")
    if create:
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputPathError(f"{option} {p}: cannot make the directory: "
                                  f"{exc.strerror or exc}") from None
    return p


def output_file(path: str | Path, option: str, what: str = "the output",
                overwrite: bool = False, example: str = "out.png") -> Path:
    """``path`` as a file to write ``what`` to: not a directory, its parents not files, and
    not an existing file unless ``overwrite``."""
    p = Path(path)
    if p.is_dir():
        raise OutputPathError(f"{option} {p}: is a directory; expected a file name for {what}, "
                              f"e.g. {p / example}")
    b = _blocker(p.parent)
    if b is not None:
        raise OutputPathError(f"{option} {p}: {b} is a file, not a directory; expected a "
                              f"directory to hold {what}")
    refuse_existing([p], overwrite)
    return p


def refuse_existing(paths: Iterable[str | Path], overwrite: bool = False,
                    what: str = "it", elsewhere: str = "") -> None:
    """Refuse when one of ``paths`` is a directory, or (without ``overwrite``) a file that
    exists; the message names the first, how many more, and ``--overwrite``. ``elsewhere``:
    how to write somewhere else instead, e.g. "--out DIR for another directory"."""
    paths = [Path(p) for p in paths]
    dirs = [p for p in paths if p.is_dir()]
    if dirs:
        raise OutputPathError(f"{dirs[0]}: is a directory; expected a file to write (move it "
                              "away or write elsewhere)")
    if overwrite:
        return
    there = [p for p in paths if p.exists() or p.is_symlink()]
    if not there:
        return
    more = f" (and {len(there) - 1} more)" if len(there) > 1 else ""
    them = "them" if len(there) > 1 else what
    alt = f", or {elsewhere}" if elsewhere else ""
    raise OutputPathError(f"{there[0]} exists{more}; not replaced: give --overwrite to replace "
                          f"{them}{alt}")
