"""The one error shape of every `ipin-loc` command.

A command raises `CommandError` (a failure: exit 1) or `UsageError` (bad arguments: exit 2);
`cli.main` prints it as one line, `ipin-loc CMD: what went wrong: where`, and returns its exit
status. Anything else that escapes a command is a bug: it is printed the same way in one line
(with `IPIN_LOC_DEBUG=1` the traceback too) and exits 1.
"""

from __future__ import annotations


class CommandError(Exception):
    """A command failed: `what` went wrong, at `where` (a path, a URL, a topic; optional)."""

    exit_status = 1

    def __init__(self, what: str, where: object | None = None) -> None:
        self.what = str(what)
        self.where = None if where is None else str(where)
        super().__init__(self.what if self.where is None else f'{self.what}: {self.where}')


class UsageError(CommandError):
    """The arguments are wrong (checked before anything is created or written)."""

    exit_status = 2


def _looks_like_place(text: str) -> bool:
    """A path (optionally with :LINE), a URL or a topic: what a library error names first."""
    return bool(text) and ' ' not in text and ('/' in text or '.' in text)


def failure(exc: BaseException, usage: bool = False) -> CommandError:
    """A library error as the command's one line: 'PATH: reason' (the libraries' shape) becomes
    what = reason, where = PATH; an OSError gives its strerror and file name."""
    cls = UsageError if usage else CommandError
    if isinstance(exc, OSError) and exc.strerror:
        return cls(exc.strerror[0].lower() + exc.strerror[1:], exc.filename)
    text = str(exc) or type(exc).__name__
    head, sep, rest = text.partition(': ')
    if sep and _looks_like_place(head):
        return cls(rest, head)
    return cls(text)
