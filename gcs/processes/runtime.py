"""Process plumbing shared by every tandem process: stop signals and fixed-rate loops."""

from __future__ import annotations

import contextlib
import os
import pathlib
import signal
import sys
import threading
import time
from collections import deque

import numpy as np

from gcs.config import Config, ConfigError, load_config


class StopRequest(threading.Event):
    """Set by the first SIGINT/SIGTERM: stop safely (land, halt, then exit). The second
    sets :attr:`force` too: stop now. ``signals`` counts them."""

    def __init__(self) -> None:
        super().__init__()
        self.force = threading.Event()
        self.signals = 0

    def request(self) -> None:
        self.signals += 1
        if self.is_set():
            self.force.set()
        self.set()


def install_stop_signals() -> StopRequest:
    """A :class:`StopRequest` set by SIGTERM or SIGINT, so a loop ends cleanly (vehicles
    safe, sockets and sessions closed, threads joined) instead of dying mid-write; a
    second signal forces."""
    stop = StopRequest()

    def _handler(signum, frame):  # noqa: ARG001
        stop.request()

    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)
    return stop


GIL_SWITCH_INTERVAL_S = 0.0005
"""The GCS's GIL switch interval for the whole run (``sys.setswitchinterval``), and
bench_floor's relay's. The loop writes run.mcap between frames and each MAVLink reader
parses in Python; a mocap sample's Zenoh callback (and then the woken loop) waits for
the GIL up to this long when one of them holds it, not CPython's default 5 ms. 5
interleaved tandem-run pairs, 5 ms vs 0.5 ms (issue 12)."""


_RT_POLICIES = (getattr(os, "SCHED_FIFO", -1), getattr(os, "SCHED_RR", -1))


@contextlib.contextmanager
def realtime(priority: int, *, prog: str):
    """Run the block under ``SCHED_FIFO`` at ``priority`` (``[realtime] priority``), as
    PX4 runs its tasks on Linux and ros2_control its update loop; 0 leaves the normal
    scheduler. Enter it on the process's main thread before the Zenoh session, the
    MAVLink readers and the loop start: threads inherit the policy of the thread that
    starts them, so Zenoh's runtime and the readers run under it too. Threads already
    running (numpy's BLAS pool) keep theirs.

    Why: on one host the woken GCS, the simulated UAV and the mocap otherwise wait
    behind whatever else the normal scheduler runs, and a few microseconds of work wait
    hundreds (issue 12: three interleaved pairs, every process of the stack SCHED_FIFO
    against none). A real lab's workstation and vehicle computers want the same.

    Refused (no root, no CAP_SYS_NICE, no rtprio limit) or not Linux: one line on
    stderr and the normal scheduler; the run goes on. Yields what applies:
    ``"SCHED_FIFO <p>"``, ``"off"`` or ``"refused"``. The calling thread's policy
    before is restored on exit, so a test that runs a node in its own process is left
    as it was."""
    if priority <= 0:
        yield "off"
        return
    if not hasattr(os, "sched_setscheduler"):
        print(f"{prog}: [realtime] priority = {priority}: no SCHED_FIFO on this platform; "
              "running on the normal scheduler", file=sys.stderr, flush=True)
        yield "refused"
        return
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        print(f"{prog}: [realtime] priority = {priority}: SCHED_FIFO refused ({exc.strerror}); running on "
              f"the normal scheduler. Allow it with an rtprio limit (limits.conf: '@realtime - rtprio "
              f"{priority}') or CAP_SYS_NICE, or set [realtime] priority = 0", file=sys.stderr, flush=True)
        yield "refused"
        return
    try:
        yield f"SCHED_FIFO {priority}"
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, *before)


@contextlib.contextmanager
def normal_scheduling():
    """Threads started inside the block get the normal scheduler, whatever the calling
    thread runs under (the viewer's web server: it must never hold a core the control
    loop is waiting for). The calling thread's policy is back on exit."""
    if not hasattr(os, "sched_getscheduler") or os.sched_getscheduler(0) not in _RT_POLICIES:
        yield
        return
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # lowering is always allowed
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, *before)


class CycleStats:
    """Compute time of each cycle (``begin()``..``end()``) and its wake-up latency (from
    the trigger — a deadline or a sample's arrival — to ``begin()``): the two figures a
    control loop is judged by."""

    def __init__(self, *, history: int = 6000) -> None:
        self.cycles = 0
        self._cycle_ns: deque[int] = deque(maxlen=history)
        self._jitter_ns: deque[int] = deque(maxlen=history)
        self._t_begin = 0

    def begin(self, trigger_ns: int | None = None) -> int:
        self._t_begin = time.monotonic_ns()
        if trigger_ns is not None:
            self._jitter_ns.append(self._t_begin - trigger_ns)
        return self._t_begin

    def end(self) -> int:
        dt = time.monotonic_ns() - self._t_begin
        self._cycle_ns.append(dt)
        self.cycles += 1
        return dt

    def stats(self) -> dict:
        """Cycle time and jitter percentiles in microseconds."""

        def pct(values: deque[int]) -> dict:
            if not values:
                return {"p50": 0.0, "p99": 0.0, "max": 0.0}
            a = np.fromiter(values, dtype=float) / 1e3
            return {
                "p50": float(np.percentile(a, 50)),
                "p99": float(np.percentile(a, 99)),
                "max": float(a.max()),
            }

        return {"cycles": self.cycles, "cycle_us": pct(self._cycle_ns), "jitter_us": pct(self._jitter_ns)}


class FixedRateLoop(CycleStats):
    """Ticks at a fixed rate on ``time.monotonic_ns``, without drift: each deadline is
    the previous one plus the period, and a cycle that overran skips the ticks it
    missed (counted) rather than running them back to back."""

    def __init__(self, rate_hz: float, *, history: int = 6000) -> None:
        super().__init__(history=history)
        self.period_ns = int(round(1e9 / rate_hz))
        self._next = time.monotonic_ns()
        self.overruns = 0

    def wait(self, stop: threading.Event | None = None) -> int:
        """Sleep to the next deadline; returns the deadline (monotonic ns)."""
        self._next += self.period_ns
        now = time.monotonic_ns()
        if now > self._next:
            missed = (now - self._next) // self.period_ns
            if missed:
                self.overruns += int(missed)
                self._next += missed * self.period_ns
        delay = (self._next - now) / 1e9
        if delay > 0:
            if stop is not None:
                stop.wait(delay)
            else:
                time.sleep(delay)
        return self._next

    def begin(self, trigger_ns: int | None = None) -> int:
        return super().begin(self._next if trigger_ns is None else trigger_ns)

    def stats(self) -> dict:
        return {**super().stats(), "overruns": self.overruns}


def load_config_or_exit(path: str | pathlib.Path | None, *, prog: str, overrides: dict | None = None) -> Config:
    """The config, or exit status 2 with one line naming the file, key and reason."""
    try:
        return load_config(path, overrides=overrides)
    except ConfigError as exc:
        print(f"{prog}: config error: {exc}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None


def ready(line: str) -> None:
    """The one line a launcher waits for before it starts the next process."""
    print(line, flush=True)


def viewer_overrides(args) -> dict:
    """``--viewer-host`` / ``--viewer-port`` as config overrides (checked like the file's)."""
    v = {}
    if getattr(args, "viewer_host", None) is not None:
        v["host"] = args.viewer_host
    if getattr(args, "viewer_port", None) is not None:
        v["port"] = args.viewer_port
    return {"viewer": v} if v else {}


class ProgressBar:
    """One line on a terminal's stderr, redrawn in place: ``label [####----] 42 % phase``.
    Only for a TTY (the caller checks): piped output and ``--json`` get nothing extra."""

    def __init__(self, label: str, *, width: int = 30, stream=None) -> None:
        self.label, self.width = label, width
        self.stream = stream or sys.stderr

    def __call__(self, done: float, total: float, note: str = "") -> None:
        frac = min(max(done / total, 0.0), 1.0) if total > 0 else 0.0
        n = round(frac * self.width)
        self.stream.write(f"\r{self.label} [{'#' * n}{'-' * (self.width - n)}] {100 * frac:3.0f} % {note:<12}")
        self.stream.flush()

    def done(self) -> None:
        self.stream.write("\n")
        self.stream.flush()
