"""`LogTail`: the last output lines of a training, for a failed job's row."""

from __future__ import annotations

import logging
import sys
import warnings

import pytest

from workers.logtail import LogTail


def test_keeps_the_last_lines_of_stdout_stderr_logging_and_warnings(
    capsys: pytest.CaptureFixture[str],
) -> None:
    tail = LogTail(lines=6)
    with tail.capturing():
        for i in range(10):
            print(f"line {i}")
        print("to stderr", file=sys.stderr)
        logging.getLogger("some.env").warning("terrain %d is odd", 7)
        warnings.warn("loss is large", UserWarning, stacklevel=1)
        sys.stdout.write("no newline yet")
    lines = tail.text().split("\n")
    # The last 6 complete lines (a warning takes two: its message and its source line), then
    # the unfinished one.
    assert lines[:4] == ["line 8", "line 9", "to stderr", "WARNING some.env: terrain 7 is odd"]
    assert "UserWarning: loss is large" in lines[4]
    assert lines[-1] == "no newline yet" and len(lines) == 7
    # Everything still reached the real streams.
    out, err = capsys.readouterr()
    assert "line 0" in out and "no newline yet" in out and "to stderr" in err


def test_capturing_restores_streams_logging_and_warnings() -> None:
    root_handlers = logging.getLogger().handlers[:]
    stdout, stderr = sys.stdout, sys.stderr
    tail = LogTail()
    with pytest.raises(RuntimeError), tail.capturing():
        print("before the crash")
        raise RuntimeError("crash")
    assert sys.stdout is stdout and sys.stderr is stderr
    assert logging.getLogger().handlers == root_handlers
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warnings.warn("after", UserWarning, stacklevel=1)
    assert len(caught) == 1  # warnings are plain warnings again, not logging records
    assert tail.text() == "before the crash"
    with pytest.raises(ValueError, match="lines"):
        LogTail(lines=0)
