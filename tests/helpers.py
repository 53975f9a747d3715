"""Helpers every test tier shares (importable as ``helpers``: tests/ is on the path
through tests/conftest.py)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def wait_until(pred: Callable[[], Any], timeout_s: float, what: str | None = None, *, period_s: float = 0.02) -> Any:
    """``pred()``'s first truthy value, polled every ``period_s`` for ``timeout_s``.

    On time-out: with ``what``, the test fails saying what it waited for; without,
    the last (falsy) value is returned for the caller to judge."""
    end = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() >= end:
            if what is not None:
                raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
            return v
        time.sleep(period_s)


def processes_mentioning(text: str) -> list[int]:
    """PIDs (not ours) whose command line mentions ``text``, e.g. a run folder that every
    child of a ``tandem run`` names: a test's check that nothing outlived it."""
    import os
    import pathlib

    found = []
    for d in pathlib.Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd:
            found.append(int(d.name))
    return found


def cpu_latency_writable() -> bool:
    """Whether this process may hold a PM QoS CPU latency request (``/dev/cpu_dma_latency``,
    what ``[realtime] cpu_dma_latency_us`` needs: root)."""
    import os

    return os.access("/dev/cpu_dma_latency", os.W_OK)


def holds_cpu_latency(pid: int) -> bool:
    """Whether a process has ``/dev/cpu_dma_latency`` open (its request lives as long)."""
    import pathlib

    for fd in pathlib.Path(f"/proc/{pid}/fd").iterdir():
        try:
            if fd.readlink() == pathlib.Path("/dev/cpu_dma_latency"):
                return True
        except OSError:
            continue
    return False


def other_cpu_latency_holders() -> list[int]:
    """Processes but this one with /dev/cpu_dma_latency open (a parallel test's GCS)."""
    import os
    import pathlib

    out = []
    for d in pathlib.Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                if holds_cpu_latency(int(d.name)):
                    out.append(int(d.name))
            except OSError:  # it ended, or is not ours to read
                continue
    return out


def fifo_allowed() -> bool:
    """Whether this process may take SCHED_FIFO (root, CAP_SYS_NICE or an rtprio limit),
    tried on a throwaway thread: what ``[realtime] priority`` needs."""
    import os
    import threading

    if not hasattr(os, "sched_setscheduler"):
        return False
    box = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except OSError:
            box.append(False)
        else:
            box.append(True)
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return box[0]


def tandem(*args: str, **kw):
    """``python -m gcs.cli ARGS`` as a subprocess in its own session (process group), so
    a test's :func:`reaper` can kill it and all its children also when the test fails."""
    import subprocess
    import sys

    return subprocess.Popen([sys.executable, "-m", "gcs.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


def finished_run(reaper, out, *args: str, timeout_s: float = 240.0) -> dict:
    """``tandem run --no-viewer ARGS --out OUT`` to its end (reaped also when the test
    fails); asserts exit 0 (showing both streams when not) and returns its metrics.json."""
    import json

    p = tandem("run", "--no-viewer", *args, "--out", str(out))
    reaper(p)
    stdout, stderr = p.communicate(timeout=timeout_s)
    assert p.returncode == 0, f"stdout:\n{stdout}\nstderr:\n{stderr}"
    return json.loads((out / "metrics.json").read_text())


def _compiled() -> bool:
    from gcs import native

    return native.mode() == "compiled"


COMPILED = _compiled()
"""The hot modules run as the mypyc build (setup.py, gcs/native.py): monkeypatching
their classes or module globals does not reach compiled callers (calls are bound at
compile time)."""


def pure_python_marks(reason: str = "monkeypatches a module that mypyc compiled") -> list:
    """``needs_pure_python`` (CI runs these again under TANDEM_PURE=1: .ci/run) and a skip
    when this process runs the compiled build."""
    import pytest

    return [pytest.mark.needs_pure_python,
            pytest.mark.skipif(COMPILED, reason=f"{reason}; runs under TANDEM_PURE=1 (.ci/run)")]


def needs_pure_python(reason: str = "monkeypatches a module that mypyc compiled"):
    """Decorator form of :func:`pure_python_marks`."""

    def mark(test):
        for m in pure_python_marks(reason):
            test = m(test)
        return test

    return mark
