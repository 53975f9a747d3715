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
parses in Python; the loop, woken by a mocap pose, waits for the GIL up to this long
when one of them holds it, not CPython's default 5 ms. 5 interleaved tandem-run pairs,
5 ms vs 0.5 ms (issue 12; measured when a Zenoh callback took each pose)."""


_RT_POLICIES = (getattr(os, "SCHED_FIFO", -1), getattr(os, "SCHED_RR", -1))
_KEPT_NORMAL: set[int] = set()
"""Threads started under :func:`normal_scheduling`: :meth:`Realtime.start` leaves them."""


def _tasks() -> set[int]:
    """This process's threads (kernel tids); empty where there is no /proc."""
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


class Realtime:
    """``[realtime] priority`` for one process: the setup runs on the normal scheduler,
    the control loop under ``SCHED_FIFO``, as ros2_control's controller manager takes
    it for its update loop and PX4 on Linux runs its tasks. Create it on the main
    thread before the Zenoh session and the links open; call :meth:`start` when the
    setup is done (imports, sockets, sessions), right before the loop. Setup under FIFO
    would hold a core for as long as an import takes (the viewer's: ~0.3 s of CPU).

    Why FIFO at all: on one host the woken GCS, the simulated UAV and the mocap
    otherwise wait behind whatever else the normal scheduler runs, and a few
    microseconds of work wait hundreds (issue 12: interleaved traced runs, every
    process of the stack under FIFO against none).

    Refused (no root, no CAP_SYS_NICE, no rtprio limit) or not Linux: one line on
    stderr and the normal scheduler; the process goes on. :meth:`restore` (on exit)
    puts every thread it changed back, so a node run inside a test's process leaves
    it as it was."""

    def __init__(self, priority: int, *, prog: str, cpu_dma_latency_us: int = -1) -> None:
        self.priority, self.prog = priority, prog
        self.outcome = "off" if priority <= 0 else "not started"
        self._tid = threading.get_native_id()
        self._before = _tasks()
        self._changed: list[tuple[int, int, object]] = []
        self.cpu_latency = CpuLatency(cpu_dma_latency_us, prog=prog)
        """``[realtime] cpu_dma_latency_us``, held by :meth:`start`, released by
        :meth:`restore` (only the GCS and the bench floor's relay ask for it)."""

    def start(self) -> str:
        """FIFO for the thread that made this object (the process's main thread: the
        loop) and every thread this process started since (Zenoh's runtime, the MAVLink
        readers), but those started under :func:`normal_scheduling` (the viewer's web
        server) and those already running then (numpy's BLAS pool); threads they start
        from now on inherit it. Returns what applies: ``"SCHED_FIFO <p>"``, ``"off"``
        or ``"refused"``. Call it once the setup is done; again, it does nothing."""
        self.cpu_latency.hold()
        if self.priority <= 0 or self.outcome != "not started":
            return self.outcome
        if not hasattr(os, "sched_setscheduler"):
            self._refused("no SCHED_FIFO on this platform")
            return self.outcome
        param = os.sched_param(self.priority)
        for tid in [self._tid, *sorted(_tasks() - self._before - _KEPT_NORMAL - {self._tid})]:
            try:
                before = os.sched_getscheduler(tid), os.sched_getparam(tid)
                os.sched_setscheduler(tid, os.SCHED_FIFO, param)
            except OSError as exc:
                if tid == self._tid:
                    self._refused(f"SCHED_FIFO refused ({exc.strerror})")
                    return self.outcome
                continue  # a thread that ended in between
            self._changed.append((tid, *before))
        self.outcome = f"SCHED_FIFO {self.priority}"
        return self.outcome

    def _refused(self, why: str) -> None:
        self.outcome = "refused"
        print(f"{self.prog}: [realtime] priority = {self.priority}: {why}; running on the normal scheduler. "
              f"Allow it with an rtprio limit (limits.conf: '@realtime - rtprio {self.priority}') or "
              "CAP_SYS_NICE, or set [realtime] priority = 0", file=sys.stderr, flush=True)

    def restore(self) -> None:
        """Every thread :meth:`start` changed back to its policy before (a thread that
        inherited FIFO later is the process's own: it ends with the process, or with
        the session or link that started it)."""
        for tid, policy, param in reversed(self._changed):
            with contextlib.suppress(OSError):
                os.sched_setscheduler(tid, policy, param)
        self._changed.clear()
        self.cpu_latency.release()


CPU_DMA_LATENCY = pathlib.Path("/dev/cpu_dma_latency")
PM_QOS_DEFAULT_US = 2_000_000_000
"""The limit with no request (the kernel's PM_QOS_CPU_LATENCY_DEFAULT_VALUE)."""


class CpuLatency:
    """A PM QoS CPU latency request (``/dev/cpu_dma_latency``) held while the loop runs.

    Why: a woken thread waits for its core to leave its idle state. On this 2-vCPU
    Firecracker VM (cpuidle driver haltpoll, guest halt polling off) that exit is on
    the mocap -> setpoint path three times (the GCS's Zenoh thread, its loop, the
    vehicle's reader); held at 0 (the cores poll when idle), interleaved traced
    tandem runs went 0.903 -> 0.703 and 0.920 -> 0.737 ms (p50), the Zenoh hop, the
    wake and the MAVLink hop each shorter (issue 12). cyclictest holds 0 by default;
    tuned's latency-performance profile asks for 1.

    The request lives as long as the file is open: the kernel drops it on close, so
    a GCS that dies releases it too (the fd is not inherited by exec'd children; a
    bare ``os.fork()`` without exec would share it and keep it alive). The host keeps
    the lowest of every holder's values. It is this host's: a vehicle's or a
    router's own computer keeps its own idle states. Refused (no write access) or
    unavailable (no such file: not Linux, a container): one line on stderr, the
    host's setting, and the process goes on."""

    def __init__(self, us: int, *, prog: str, path: pathlib.Path = CPU_DMA_LATENCY) -> None:
        self.us, self.prog, self.path = us, prog, path
        self.outcome = "off" if us < 0 else "not held"
        self._fd: int | None = None

    def hold(self) -> str:
        """Write the request and keep the file open. Returns ``"<us> us"``, ``"off"``,
        ``"refused"`` or ``"unavailable"`` (no such file); again, it does nothing."""
        if self.us < 0 or self._fd is not None or self.outcome in ("refused", "unavailable"):
            return self.outcome
        try:
            # Not inherited (os.open's default, PEP 446): a child exec'd by the GCS (the
            # mocap bridge) must not keep the request alive after the GCS is gone.
            fd = os.open(self.path, os.O_WRONLY)
        except FileNotFoundError:
            # Not Linux, or a container without the device: nothing to ask, nothing a
            # user can grant. Said once, distinct from a refusal.
            self.outcome = "unavailable"
            print(f"{self.prog}: [realtime] cpu_dma_latency_us = {self.us}: {self.path} is not on this host "
                  "(not Linux, or a container without it); the host's idle states as they are",
                  file=sys.stderr, flush=True)
            return self.outcome
        except OSError as exc:
            return self._refused(f"{self.path}: {exc.strerror}")
        try:
            # The kernel takes a 32-bit binary value (or an ASCII hex string).
            os.write(fd, self.us.to_bytes(4, sys.byteorder, signed=True))
        except OSError as exc:
            os.close(fd)
            return self._refused(f"writing {self.path}: {exc.strerror}")
        self._fd = fd
        self.outcome = f"{self.us} us"
        return self.outcome

    def _refused(self, why: str) -> str:
        self.outcome = "refused"
        print(f"{self.prog}: [realtime] cpu_dma_latency_us = {self.us}: {why}; the host's idle states "
              "as they are (woken threads may wait longer). Give this user write access (a udev rule: "
              "README, Configuration) or set [realtime] cpu_dma_latency_us = -1", file=sys.stderr, flush=True)
        return self.outcome

    def release(self) -> None:
        """Close the file: the kernel drops the request."""
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)
            self.outcome = "released"


def cpu_latency_limit_us(path: pathlib.Path = CPU_DMA_LATENCY) -> int | None:
    """The host's CPU latency limit now (the lowest request of every holder;
    :data:`PM_QOS_DEFAULT_US` when none), or None when it cannot be read (root's only
    by default). Opening the file adds a request at the default value for as long as
    it is open, which lowers nothing: the read does not move what it reads."""
    try:
        with open(path, "rb") as f:
            raw = f.read(4)
    except OSError:
        return None
    return int.from_bytes(raw, sys.byteorder, signed=True) if len(raw) == 4 else None


@contextlib.contextmanager
def realtime(priority: int, *, prog: str, cpu_dma_latency_us: int = -1):
    """A :class:`Realtime` for the block, restored when it ends however it ends."""
    rt = Realtime(priority, prog=prog, cpu_dma_latency_us=cpu_dma_latency_us)
    try:
        yield rt
    finally:
        rt.restore()


def _python_threads() -> set[int]:
    return {t.native_id for t in threading.enumerate() if t.native_id is not None}


@contextlib.contextmanager
def normal_scheduling():
    """The Python threads started inside the block stay on the normal scheduler (the
    viewer's web server: it must never hold a core the control loop waits for, nor run
    as an import under FIFO): the calling thread is lowered for the block when it runs
    under FIFO, and a later :meth:`Realtime.start` leaves them out. Only Python
    threads: a native one that appears meanwhile (Zenoh starts its receive threads
    when a link comes up, whenever that is) is not the block's, and start() takes it."""
    before = _python_threads()
    lowered = None
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) in _RT_POLICIES:
        lowered = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # lowering is always allowed
    try:
        yield
    finally:
        _KEPT_NORMAL.update(_python_threads() - before - {threading.get_native_id()})
        if lowered is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, *lowered)


def normal_child() -> None:
    """A ``preexec_fn`` part: the child process starts on the normal scheduler, whatever
    the thread that spawned it runs under (its imports never run under FIFO; it takes
    its own ``[realtime] priority`` when its setup is done)."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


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
        self.next_deadline()
        delay = (self._next - time.monotonic_ns()) / 1e9
        if delay > 0:
            if stop is not None:
                stop.wait(delay)
            else:
                time.sleep(delay)
        return self._next

    def next_deadline(self) -> int:
        """Advance to the next deadline and return it (monotonic ns), for a caller that
        waits on something else until then (:meth:`wait` sleeps)."""
        self._next += self.period_ns
        now = time.monotonic_ns()
        if now > self._next:
            missed = (now - self._next) // self.period_ns
            if missed:
                self.overruns += int(missed)
                self._next += missed * self.period_ns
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
