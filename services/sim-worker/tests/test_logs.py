"""Structured logs written behind: a process whose stderr nobody reads goes on logging without waiting, and every
record arrives, in order, once it is read."""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import textwrap

CHILD = textwrap.dedent(
    """
    import logging, threading, time
    from vrx_sim.worker import logs

    logs.configure("INFO", behind=True, setup=lambda: print("setup", threading.current_thread().name, flush=True))
    log = logging.getLogger("child")
    for i in range(3000):  # ~0.4 MB of lines: a pipe holds 64 kB, and nobody reads this one yet
        log.info("line %d", i, extra={"i": i})
    try:
        raise ValueError("boom")
    except ValueError:
        log.exception("it failed")
    print("logged", flush=True)
    """
)


def test_records_go_behind_a_stderr_nobody_reads_and_all_arrive_in_order() -> None:
    child = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert child.stdout is not None
        printed = b""
        while b"logged\n" not in printed:
            ready, _, _ = select.select([child.stdout], [], [], 30.0)
            assert ready, f"the child waited on its stderr (printed so far: {printed!r})"
            more = os.read(child.stdout.fileno(), 4096)
            assert more, f"the child ended early (printed: {printed!r})"
            printed += more
        out = printed.decode().splitlines()
        assert "setup vrx-log" in out  # the logging thread ran its setup
        _, raw = child.communicate(timeout=60.0)
        err = raw.decode()
    finally:
        child.kill()
    assert child.returncode == 0, err[-2000:]
    records = [json.loads(line) for line in err.splitlines()]
    lines = [r for r in records if r["msg"].startswith("line ")]
    assert [r["i"] for r in lines] == list(range(3000))
    assert all(r["msg"] == f"line {r['i']}" and r["logger"] == "child" for r in lines)
    (failed,) = (r for r in records if r["msg"] == "it failed")
    assert failed["level"] == "error" and "ValueError: boom" in failed["exc"]
