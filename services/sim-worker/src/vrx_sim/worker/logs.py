"""Structured logs: one JSON object per line on stderr, with the `extra` fields of each record.

`configure(behind=True)` (the sim-worker, the session service) hands every record to one logging thread that
formats and writes it: a write to stderr can wait in the kernel (a log file while the disk's journal commits, a
pipe whose reader lags), and the thread that logged (a real-time tick thread, an event loop) must not wait with it.
"""

from __future__ import annotations

import atexit
import json
import logging
import queue
import sys
import threading
from collections.abc import Callable
from typing import Any

_STANDARD = set(logging.makeLogRecord({}).__dict__) | {"message", "asctime", "taskName"}


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "ts": round(record.created, 6),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for key, value in record.__dict__.items():
            if key not in _STANDARD and not key.startswith("_"):
                out[key] = value
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


class _StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """Writes to whatever sys.stderr is at each record, not the one at configure time (a replaced stream, such
    as a test runner's capture that has been closed since, must not break the threads that still log)."""

    @property  # type: ignore[override]
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, _value: Any) -> None:
        pass


class _HandOver(logging.Handler):
    """Puts each record, its message rendered (arguments may change later), on the logging thread's queue."""

    def __init__(self, records: queue.SimpleQueue[logging.LogRecord | None]) -> None:
        super().__init__()
        self.records = records

    def emit(self, record: logging.LogRecord) -> None:
        record.msg, record.args = record.getMessage(), None
        self.records.put(record)


class _LogThread:
    """Writes the records handed over, in order; at exit, what is still queued (bounded wait: a stderr nobody
    reads must not keep the process from exiting)."""

    EXIT_WAIT_S = 5.0

    def __init__(self, handler: logging.Handler, setup: Callable[[], object] | None) -> None:
        self.records: queue.SimpleQueue[logging.LogRecord | None] = queue.SimpleQueue()
        self.handler = handler
        self.setup = setup
        self.thread = threading.Thread(target=self._run, name="vrx-log", daemon=True)
        self.thread.start()
        atexit.register(self.stop)

    def _run(self) -> None:
        if self.setup is not None:
            self.setup()
        while (record := self.records.get()) is not None:
            self.handler.handle(record)

    def stop(self) -> None:
        self.records.put(None)
        self.thread.join(self.EXIT_WAIT_S)


_thread: _LogThread | None = None


def configure(level: str = "INFO", behind: bool = False, setup: Callable[[], object] | None = None) -> None:
    """JSON lines on stderr for the whole process (replaces handlers already on the root logger). `behind`: written
    by one logging thread, which runs `setup` first (its scheduling policy, say); not for a process that forks
    workers after this call (a child has no such thread)."""
    global _thread
    handler: logging.Handler = _StderrHandler()
    handler.setFormatter(JsonFormatter())
    if behind:
        if _thread is not None:
            _thread.stop()
        _thread = _LogThread(handler, setup)
        handler = _HandOver(_thread.records)
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
