"""Ctrl-C in a terminal signals the whole foreground process group: a render worker process (real, with its GL
context) ignores it, so it prints no KeyboardInterrupt traceback, and exits cleanly when its parent stops it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading

import pytest

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

# A parent as the services are one: starts a worker, waits for Ctrl-C, then stops the worker and says how it ended.
# With "storm" it ignores the Ctrl-Cs sent while the worker starts (until the worker is up), then waits for a line
# on stdin (the test's storm has ended) before a Ctrl-C stops it again.
PARENT = """
import signal, sys, time
from render_service.worker.pool import WorkerClient, WorkerSpec
worker = WorkerClient(WorkerSpec("http://127.0.0.1:9", "token", None, 1 << 20, 5.0))
storm = sys.argv[1] == "storm"
if storm:
    signal.signal(signal.SIGINT, lambda *_: None)
    print("starting", flush=True)
worker.start()
try:
    print(worker.pid, flush=True)
    if storm:
        sys.stdin.readline()  # the storm is over: Ctrl-C may stop the parent again,
        time.sleep(0.3)  # once a Ctrl-C still in flight has landed on the ignoring handler
        signal.signal(signal.SIGINT, signal.default_int_handler)
        print("armed", flush=True)
    time.sleep(60)
except KeyboardInterrupt:
    proc = worker._proc
    time.sleep(0.5)  # the worker got the same signal: let it act on it before it is told to stop
    alive = proc.is_alive()
    worker.stop()
    print(f"alive={alive} exitcode={proc.exitcode}", flush=True)
"""


def ctrl_c(storm: bool) -> tuple[str, str]:
    """Run the parent in its own process group (as a terminal's job), Ctrl-C it: its stdout and stderr."""
    parent = subprocess.Popen([sys.executable, "-c", PARENT, "storm" if storm else "once"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    stop = threading.Event()

    def storm_until_started() -> None:
        while not stop.wait(0.01):
            try:
                os.killpg(parent.pid, signal.SIGINT)
            except ProcessLookupError:  # the parent is gone (the worker failed to start)
                return

    try:
        assert parent.stdout is not None
        sender = threading.Thread(target=storm_until_started)
        if storm:
            assert parent.stdout.readline().strip() == "starting"
            sender.start()
        line = parent.stdout.readline()
        stop.set()
        if storm:
            sender.join()
        assert line.strip().isdigit(), f"the worker did not start: {parent.communicate(timeout=30)}"
        worker_pid = int(line)
        if storm:
            assert parent.stdin is not None
            parent.stdin.write("\n")
            parent.stdin.flush()
            assert parent.stdout.readline().strip() == "armed", parent.communicate(timeout=30)
        assert os.getpgid(worker_pid) == parent.pid, "the worker is in its parent's process group"
        os.killpg(parent.pid, signal.SIGINT)
        out, err = parent.communicate(timeout=30)
    finally:
        stop.set()
        if parent.poll() is None:
            parent.kill()
            parent.wait()
    assert parent.returncode == 0, err
    return out, err


def test_ctrl_c_on_the_process_group_stops_a_worker_without_a_traceback() -> None:
    out, err = ctrl_c(storm=False)
    assert out.strip() == "alive=True exitcode=0", (out, err)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err


def test_ctrl_c_while_a_worker_starts_prints_no_traceback_either() -> None:
    """Ctrl-C every 10 ms from before the worker process exists until its GL context is up (its interpreter's
    start-up and imports included): the worker neither dies nor prints."""
    out, err = ctrl_c(storm=True)
    assert out.strip() == "alive=True exitcode=0", (out, err)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
