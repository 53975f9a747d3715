"""``tandem mocap-bridge --config F``: a real mocap system (libmotioncapture) onto Zenoh.

It reads the system named by ``[mocap.source]`` (``system``, ``hostname``, ``options``
passed to ``motioncapture.connect``) and publishes each configured vehicle's rigid
body exactly as the simulated mocap does: one ``MocapPose`` per body per frame on
``tandem/<dep>/mocap/<vehicle>/pose`` (the vehicle's name, not the rigid body's),
converted to ENU once, here (:func:`gcs.adapters.mocap_source.pose_to_enu`, ``up_axis``),
with the run's Zenoh security (user ``mocap``). Only tracked bodies are published
(libmotioncapture leaves untracked ones out of a frame), so ``tracking_valid`` is true.
A body's pose with a non-finite position or a quaternion that cannot be normalised is
dropped for that frame and counted (a status warning: ``<vehicle>: N pose(s) dropped``);
the other bodies are published and the bridge keeps running.

Stamps, judged on this host's clock: ``t_ns`` is the frame's receipt
(``time.monotonic_ns()`` when ``waitForNextFrame`` returned) minus ``latency_s`` (the
Python binding of libmotioncapture 1.1 exposes no latency, timestamp or frame number of
the system: only ``connect``, ``waitForNextFrame`` and ``rigidBodies``); ``seq`` counts
the frames this bridge received, from 1 at each connection.

Why two processes: ``motioncapture.connect`` holds the GIL while it waits for the
server and has no timeout (a thread doing it freezes every other thread of its
process; checked). So the bridge forks a *reader* that does nothing but connect and
read frames, and passes them over a pipe; the bridge process itself never calls the
library, keeps its Zenoh session, status and deadlines, and when the server has not
answered within ``connect_timeout_s`` it kills the reader, prints one line naming the
system, hostname and timeout, and exits with status 3. The reader dies with the bridge
(``PR_SET_PDEATHSIG``).

Status, once a second on ``tandem/<dep>/mocap/bridge/status``: a
:class:`gcs.adapters.schemas.MocapBridgeStatus` (``application/json;
tandem.MocapBridgeStatus.v1``): ``state`` (connecting, connected, stalled, error),
``error``, ``frames``, ``rate_hz``, per vehicle ``body_rate_hz`` and ``body_age_s``,
``missing`` vehicles and the current ``warnings`` (a body not tracked for a second, a
rate outside ``[rate_min_hz, rate_max_hz]``). Every 5 s the same figures go to stdout,
and a warning is printed when it starts and when it clears. Once connected it prints
``mocap-bridge up: <system> at <hostname>, bodies ...`` (the line to wait for).

Exit status: 0 stopped (signal, ``--duration``); 1 the reader died, or no frame for
:data:`STALL_EXIT_S` (so a supervisor reconnects); 2 a config error; 3 no connection.

``tandem gcs`` runs the bridge as its child when ``backend = "motioncapture"``
(:class:`BridgeSupervisor`) and restarts it with backoff whenever it exits.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import pathlib
import select
import signal
import struct
import subprocess
import sys
import threading
import time

import msgspec

from gcs.adapters.mocap_source import BadPose, RateBook, pose_to_enu
from gcs.config import Config, MocapSource, save_config
from gcs.processes.runtime import Realtime, normal_child, realtime

EXIT_NO_CONNECTION = 3
EXIT_READER_LOST = 1
STALL_EXIT_S = 10.0
"""Connected but no frame for this long: exit 1, so the supervisor connects afresh."""
_STATUS_PERIOD_NS = 1_000_000_000
_PRINT_PERIOD_NS = 5_000_000_000
_LEN = struct.Struct("<I")


# --- the reader: the only code that calls libmotioncapture -----------------------------


def _die_with_parent(sig: int) -> None:
    """Linux: this process gets ``sig`` when its parent dies, however it dies."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, sig)  # PR_SET_PDEATHSIG


def _send(fd: int, msg: list) -> None:
    data = msgspec.msgpack.encode(msg)
    os.write(fd, _LEN.pack(len(data)) + data)


def _reported_latency_ns(mc) -> int | None:
    """The system's own exposure-to-now latency, if the binding ever exposes it."""
    lat = getattr(mc, "latency", None)
    if lat is None:
        return None
    try:
        return int(sum(float(x.value) for x in lat) * 1e9)
    except (TypeError, AttributeError):
        return None


def _reader(fd: int, src: MocapSource, rigid: frozenset[str]) -> None:
    """The forked reader: connect, then one message a frame; never returns. It stays
    on the normal scheduler (forked before the bridge takes ``[realtime]``): how each
    vendor's SDK waits for a frame is not ours to vouch for, and one that polls would
    hold a core under FIFO."""
    code = 0
    try:
        _die_with_parent(signal.SIGKILL)
        # A terminal's Ctrl-C is for the bridge, which ends the reader; SIGTERM kills at
        # once even inside the library's C++ (the default action needs no GIL).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        import motioncapture

        opts = dict(src.options)
        if src.hostname:
            opts["hostname"] = src.hostname
        mc = motioncapture.connect(src.system, opts)
        _send(fd, ["connected"])
        latency_ns = int(src.latency_s * 1e9)
        seq = 0
        while True:
            mc.waitForNextFrame()
            t_rx = time.monotonic_ns()
            lat = _reported_latency_ns(mc)
            seq += 1
            bodies = []
            for name, rb in mc.rigidBodies.items():
                if name in rigid:
                    p, q = rb.position, rb.rotation
                    bodies.append([name, float(p[0]), float(p[1]), float(p[2]),
                                   float(q.w), float(q.x), float(q.y), float(q.z)])
            _send(fd, ["frame", seq, t_rx - (latency_ns if lat is None else lat), t_rx, bodies])
    except BrokenPipeError:
        code = 0  # the bridge is gone
    except BaseException as exc:  # noqa: BLE001 - whatever the library throws goes to the bridge
        code = 1
        with contextlib.suppress(OSError):
            _send(fd, ["error", f"{type(exc).__name__}: {exc}".splitlines()[0][:500]])
    os._exit(code)


class _Frames:
    """Length-prefixed messages from the reader's pipe."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._buf = bytearray()
        self.eof = False

    def read(self) -> list[list]:
        try:
            chunk = os.read(self.fd, 1 << 16)
        except BlockingIOError:
            return []
        if not chunk:
            self.eof = True
        self._buf += chunk
        out = []
        while len(self._buf) >= 4:
            (n,) = _LEN.unpack_from(self._buf)
            if len(self._buf) < 4 + n:
                break
            out.append(msgspec.msgpack.decode(bytes(self._buf[4:4 + n])))
            del self._buf[:4 + n]
        return out


# --- the bridge ------------------------------------------------------------------------


def _where(src: MocapSource) -> str:
    return f"{src.system} at {src.hostname or '(no hostname)'}"


def run(cfg: Config, *, stop: threading.Event, duration_s: float | None = None) -> int:
    """The bridge until ``stop``, ``duration_s``, no connection or a lost reader; the
    exit status (module docstring)."""
    src = cfg.mocap.source
    vehicle_of = {rigid: vehicle for vehicle, rigid in src.bodies.items()}
    with realtime(cfg.realtime.priority, prog="mocap-bridge") as rt:
        return _run(cfg, src, vehicle_of, stop, duration_s, rt)


def _run(cfg: Config, src: MocapSource, vehicle_of: dict[str, str], stop: threading.Event,
         duration_s: float | None, rt: Realtime) -> int:
    r_fd, w_fd = os.pipe()
    pid = os.fork()  # before any Zenoh thread exists in this process
    if pid == 0:
        os.close(r_fd)
        _reader(w_fd, src, frozenset(vehicle_of))
    os.close(w_fd)
    os.set_blocking(r_fd, False)
    t0 = time.monotonic_ns()
    deadline_ns = t0 + int(src.connect_timeout_s * 1e9)
    t_end = None if duration_s is None else t0 + int(duration_s * 1e9)
    print(f"mocap-bridge: connecting to {_where(src)} (connect_timeout_s {src.connect_timeout_s:g})", flush=True)
    try:
        return _bridge(cfg, src, vehicle_of, _Frames(r_fd), stop, deadline_ns, t_end, rt)
    finally:
        _end_reader(pid)
        os.close(r_fd)


def _end_reader(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)  # it holds nothing worth a clean exit: sockets only
    with contextlib.suppress(ChildProcessError):
        os.waitpid(pid, 0)


def frame_poses(bodies: list, vehicle_of: dict[str, str], up_axis: str, book: RateBook, t_rx_ns: int) -> list:
    """(vehicle, ENU position, ENU quaternion) of each usable body of one frame (the
    reader's ``[rigid body, x, y, z, qw, qx, qy, qz]`` rows). A body whose pose cannot
    be used (:class:`~gcs.adapters.mocap_source.BadPose`) is left out of this frame and
    counted in ``book``: one bad body never ends the bridge nor hides the others."""
    out = []
    for name, x, y, z, qw, qx, qy, qz in bodies:
        v = vehicle_of[name]
        try:
            pos, quat = pose_to_enu((x, y, z), (qw, qx, qy, qz), up_axis)
        except BadPose as exc:
            book.drop(v, t_rx_ns, str(exc))
            continue
        out.append((v, pos, quat))
    return out


def _bridge(cfg, src, vehicle_of, frames: _Frames, stop, deadline_ns, t_end, rt: Realtime) -> int:
    from gcs.adapters.bus import Bus, zenoh_settings
    from gcs.adapters.schemas import MocapBridgeStatus, MocapPose

    vehicles = list(src.bodies)
    with Bus(zenoh_settings(cfg, role="mocap"), deployment=cfg.deployment.name, node="mocap-bridge") as bus:
        pubs = bus.frame_publisher({v: bus.keys.mocap_pose(v) for v in vehicles}, MocapPose)
        status_pub = bus.publisher(bus.keys.mocap_bridge_status(), MocapBridgeStatus)
        rt.start()  # the session's threads too
        state, error = "connecting", ""
        book: RateBook | None = None
        seq_status = 0
        next_status = time.monotonic_ns()
        next_print = next_status + _PRINT_PERIOD_NS
        warned: set[str] = set()

        def publish(now_ns: int) -> dict:
            nonlocal seq_status
            seq_status += 1
            rep = book.report(now_ns) if book is not None else {}
            status_pub.put(MocapBridgeStatus(t_ns=now_ns, seq=seq_status, system=src.system, hostname=src.hostname,
                                             state=state, error=error, frames=book.frames if book else 0, **rep))
            return rep

        def give_up(line: str, code: int) -> int:
            nonlocal state, error
            state, error = "error", line
            print(f"mocap-bridge: error: {line}", file=sys.stderr, flush=True)
            publish(time.monotonic_ns())
            return code

        while True:
            now = time.monotonic_ns()
            if stop.is_set() or (t_end is not None and now >= t_end):
                print("mocap-bridge: stopped", flush=True)
                return 0
            if state == "connecting" and now >= deadline_ns:
                return give_up(f"{_where(src)} did not answer within connect_timeout_s = "
                               f"{src.connect_timeout_s:g} s (is the server streaming, and the address right?)",
                               EXIT_NO_CONNECTION)
            wait_ns = min(next_status, deadline_ns if state == "connecting" else next_status) - now
            # Short waits: a stop signal does not interrupt select (PEP 475), so poll it.
            select.select([frames.fd], [], [], max(0.0, min(wait_ns / 1e9, 0.1)))
            for msg in frames.read():
                kind = msg[0]
                if kind == "frame":
                    _, seq, t_exp, t_rx, bodies = msg
                    got = frame_poses(bodies, vehicle_of, src.up_axis, book, t_rx)
                    poses = [(v, MocapPose(t_ns=max(0, t_exp), seq=seq, body=v, position_m=pos,
                                           quaternion_wxyz=quat, tracking_valid=True, frame_bodies=len(got)))
                             for v, pos, quat in got]
                    pubs.put_frame(poses)  # the frame's bodies together (bus.FramePublisher)
                    book.frame(t_rx, {v: t_exp for v, _ in poses})
                    if state == "stalled":
                        state = "connected"
                elif kind == "connected":
                    state = "connected"
                    book = RateBook(vehicles, rate_min_hz=src.rate_min_hz, rate_max_hz=src.rate_max_hz,
                                    t_start_ns=time.monotonic_ns())
                    print(f"mocap-bridge up: {_where(src)}, bodies "
                          + ", ".join(f"{v}={r}" for v, r in src.bodies.items()), flush=True)
                elif kind == "error":
                    verb = "connect failed" if state == "connecting" else "read failed"
                    return give_up(f"{_where(src)}: {verb}: {msg[1]}",
                                   EXIT_NO_CONNECTION if state == "connecting" else EXIT_READER_LOST)
            if frames.eof:
                return give_up(f"{_where(src)}: the reader process exited", EXIT_READER_LOST)
            now = time.monotonic_ns()
            if book is not None:
                last = book.last_frame_ns() or book.t_start_ns
                if now - last >= 1_000_000_000:
                    state = "stalled"
                if now - last >= STALL_EXIT_S * 1e9:
                    return give_up(f"{_where(src)}: no frame for {STALL_EXIT_S:g} s", EXIT_READER_LOST)
            if now >= next_status:
                next_status = now + _STATUS_PERIOD_NS
                rep = publish(now)
                if rep:
                    for w in set(rep["warnings"]) - warned:
                        print(f"mocap-bridge: warning: {w}", file=sys.stderr, flush=True)
                    for w in warned - set(rep["warnings"]):
                        print(f"mocap-bridge: cleared: {w}", flush=True)
                    warned = set(rep["warnings"])
                    if now >= next_print:
                        next_print = now + _PRINT_PERIOD_NS
                        bodies_txt = ", ".join(
                            f"{v} {rep['body_rate_hz'][v]:.0f} Hz age "
                            + (f"{rep['body_age_s'][v] * 1e3:.0f} ms" if v in rep["body_age_s"] else "-")
                            for v in vehicles)
                        print(f"mocap-bridge: {state}, {rep['rate_hz']:.1f} Hz; {bodies_txt}", flush=True)


def cmd_mocap_bridge(cfg: Config, *, duration_s: float | None, stop: threading.Event) -> int:
    """``tandem mocap-bridge`` after its arguments (gcs/cli.py): the bridge's exit status."""
    if cfg.mocap.source.backend != "motioncapture":
        print('tandem mocap-bridge: [mocap.source] backend is "zenoh": poses are already on Zenoh, '
              'nothing to bridge (set backend = "motioncapture")', file=sys.stderr)
        return 2
    return run(cfg, stop=stop, duration_s=duration_s)


# --- tandem gcs's supervision of the bridge --------------------------------------------


class BridgeSupervisor:
    """``tandem mocap-bridge`` as a child of ``tandem gcs``: started on enter, restarted
    with backoff (``backoff_s`` doubling to ``backoff_max_s``; back to the start after
    a run of 30 s) whenever it exits, stopped on exit. Its output is appended to
    ``out_dir/logs/mocap-bridge.log``; each exit is printed in one line. Never blocks
    the GCS: the child runs in its own session, watched by a thread."""

    def __init__(self, cfg: Config, out_dir: pathlib.Path, *, backoff_s: float = 0.5, backoff_max_s: float = 10.0) -> None:
        self.cfg = cfg
        self.out_dir = pathlib.Path(out_dir)
        self.backoff_s = backoff_s
        self.backoff_max_s = backoff_max_s
        self.starts = 0
        self.exits: list[int] = []
        self._stop = threading.Event()
        self._proc: subprocess.Popen | None = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="mocap-bridge-supervisor", daemon=True)

    def __enter__(self) -> BridgeSupervisor:
        (self.out_dir / "logs").mkdir(parents=True, exist_ok=True)
        self.config_path = self.out_dir / "mocap_bridge.toml"
        # The GCS's config, overrides included; it may hold a signing key, so the file is
        # created 0600 (never readable by others, not even between create and chmod).
        # An old file is removed first: O_CREAT keeps an existing file's mode.
        with contextlib.suppress(FileNotFoundError):
            self.config_path.unlink()
        os.close(os.open(self.config_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        save_config(self.cfg, self.config_path)  # writes into the file, keeping its mode
        self.log_path = self.out_dir / "logs" / "mocap-bridge.log"
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        with self._lock:
            proc = self._proc
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        backoff = self.backoff_s
        argv = [sys.executable, "-m", "gcs.cli", "mocap-bridge", "--config", str(self.config_path)]
        while not self._stop.is_set():
            with self._lock, open(self.log_path, "a", encoding="utf-8") as log:
                if self._stop.is_set():
                    return
                self._proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                              env=dict(os.environ, PYTHONUNBUFFERED="1"),
                                              preexec_fn=_bridge_child_setup,
                                              start_new_session=True)
            self.starts += 1
            t_start = time.monotonic()
            while self._proc.poll() is None and not self._stop.is_set():
                self._stop.wait(0.1)
            if self._stop.is_set():
                return
            rc = self._proc.returncode
            self.exits.append(rc)
            if time.monotonic() - t_start > 30.0:
                backoff = self.backoff_s
            print(f"gcs: mocap bridge exited with {rc} ({_last_line(self.log_path)}); restarting in {backoff:g} s",
                  flush=True)
            self._stop.wait(backoff)
            backoff = min(backoff * 2.0, self.backoff_max_s)


def _bridge_child_setup() -> None:
    """The bridge child, between fork and exec: it dies with the GCS, and starts on the
    normal scheduler (the GCS's supervising thread runs under FIFO; the bridge takes
    its own priority when its setup is done)."""
    _die_with_parent(signal.SIGTERM)
    normal_child()


def _last_line(path: pathlib.Path) -> str:
    try:
        lines = [ln for ln in path.read_text(encoding="utf-8", errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "no log"
    return lines[-1][:300] if lines else "no output"


def mocap_bridge_for(cfg: Config, out_dir: pathlib.Path):
    """What ``tandem gcs`` enters beside its Zenoh session: the bridge's supervisor with
    ``backend = "motioncapture"``, nothing otherwise."""
    if cfg.mocap.source.backend == "motioncapture":
        return BridgeSupervisor(cfg, out_dir)
    return contextlib.nullcontext()
