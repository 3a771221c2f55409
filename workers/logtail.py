"""The last lines a training printed, logged or warned: stored with a failed job's traceback.

A failure's traceback says where it raised; the lines before it (a NaN warning, an env's own
message) often say why. `LogTail.capturing()` tees `sys.stdout` and `sys.stderr` (so the worker's
own log, e.g. Ray's, still gets every line), adds a handler to the root logger and routes
`warnings` through logging, and keeps only the last `lines` lines:

>>> tail = LogTail(lines=2)
>>> with tail.capturing():
...     print("one"); print("two"); print("three")
one
two
three
>>> tail.text()
'two\\nthree'
"""

from __future__ import annotations

import contextlib
import logging
import sys
import warnings
from collections import deque
from collections.abc import Iterator
from typing import TextIO


class _Tee:
    """A text stream that writes through to `stream` and into the tail."""

    def __init__(self, stream: TextIO, tail: LogTail) -> None:
        self._stream = stream
        self._tail = tail

    def write(self, text: str) -> int:
        self._tail.feed(text)
        return self._stream.write(text)

    def flush(self) -> None:
        self._stream.flush()

    def __getattr__(self, name: str) -> object:  # isatty, fileno, encoding: the real stream's
        return getattr(self._stream, name)


class _TailHandler(logging.Handler):
    def __init__(self, tail: LogTail) -> None:
        super().__init__(level=logging.INFO)
        self.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        self._tail = tail

    def emit(self, record: logging.LogRecord) -> None:
        self._tail.feed(self.format(record).rstrip("\n") + "\n")


class LogTail:
    """The last `lines` complete lines fed to it (a partial last line is kept as well)."""

    def __init__(self, *, lines: int = 50) -> None:
        if lines < 1:
            raise ValueError(f"lines: must be >= 1, got {lines}")
        self._lines: deque[str] = deque(maxlen=lines)
        self._partial = ""

    def feed(self, text: str) -> None:
        *complete, self._partial = (self._partial + text).split("\n")
        self._lines.extend(complete)

    def text(self) -> str:
        return "\n".join([*self._lines, self._partial] if self._partial else self._lines)

    @contextlib.contextmanager
    def capturing(self) -> Iterator[LogTail]:
        handler = _TailHandler(self)
        root = logging.getLogger()
        captured_before = logging.getLogger("py.warnings").handlers[:]
        root.addHandler(handler)
        logging.captureWarnings(True)
        try:
            with (
                # A fresh filter state: each job shows its warnings once, even ones an earlier
                # job in this worker process showed already.
                warnings.catch_warnings(),
                contextlib.redirect_stdout(_Tee(sys.stdout, self)),
                contextlib.redirect_stderr(_Tee(sys.stderr, self)),
            ):
                yield self
        finally:
            logging.captureWarnings(False)
            root.removeHandler(handler)
            logging.getLogger("py.warnings").handlers[:] = captured_before
