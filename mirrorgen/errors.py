"""One exception type for everything the user can fix, rendered as a single line.

The CLI catches :class:`MirrorgenError` and prints ``error: <message>`` without a traceback,
so every raise site must say *where* (file, demo, key) and *what to do*.
"""
from __future__ import annotations


class MirrorgenError(Exception):
    """A problem in the input data or the run, explained for the user.

    ``exit_code`` follows the documented convention: 1 data/run error, 2 usage error,
    3 validation below the requested success rate.
    """

    exit_code = 1

    def __init__(self, message: str, *, file: str | None = None, demo: str | None = None,
                 key: str | None = None, hint: str | None = None):
        self.message = message
        self.file = file
        self.demo = demo
        self.key = key
        self.hint = hint
        super().__init__(self.one_line())

    def one_line(self) -> str:
        where = [p for p in (self.file, self.demo and f"demo {self.demo}", self.key and f"key {self.key}") if p]
        text = (": ".join(where) + ": " if where else "") + self.message
        if self.hint:
            text += f" ({self.hint})"
        return " ".join(text.split())

    def at(self, *, file: str | None = None, demo: str | None = None,
           key: str | None = None) -> "MirrorgenError":
        """The same error placed where the caller knows it happened: a lower layer (geometry,
        scene) raises without a file or demo, the layer that read them adds them. Given fields
        replace the error's own; the message, hint and exit code stay. Raise it ``from None``.

        >>> MirrorgenError("bad quaternion", hint="see --rule").at(file="a.hdf5", demo="demo_0",
        ...                                                         key="obs/x").one_line()
        'a.hdf5: demo demo_0: key obs/x: bad quaternion (see --rule)'
        """
        placed = MirrorgenError(self.message, file=file or self.file, demo=demo or self.demo,
                                key=key or self.key, hint=self.hint)
        placed.exit_code = self.exit_code
        return placed


class UsageError(MirrorgenError):
    exit_code = 2
