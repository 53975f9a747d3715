"""Helpers of the integration tier: free loopback ports, run configs, real node
processes that are always terminated and reaped, a pymavlink client with one reader.

Fixtures (any integration test can use them):

- ``write_config(overrides=None, *, resolve_ports=True, name="config.toml")`` ->
  ``(cfg, path)``: the default config with ``overrides`` (a nested dict merged by
  :func:`gcs.config.load_config`) and, unless ``resolve_ports=False``, a free Zenoh hub
  and a free MAVLink port per UAV on 127.0.0.1, saved in the test's ``tmp_path``.
- ``spawn``: a :class:`Spawner` (function scope); ``spawn.uav(path, name)`` starts
  ``python -m vehicles_sim uav`` and waits for its ready line; ``spawn.start(name, argv,
  ready_text=...)`` starts anything. Every child is terminated (SIGTERM, then SIGKILL)
  and reaped when the test ends, also when it failed. ``module_spawn``: the same for a
  module-scoped fixture.
- ``mav_client(port, **kw)`` -> :class:`MavClient`, closed at the end of the test.
- ``itest``: this module's helpers for module-scoped fixtures (``free_udp_port``,
  ``free_tcp_port``, ``write_config_in(dir, overrides)``, ``MavClient``, ``Spawner``).
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil

import collections  # noqa: E402
import pathlib  # noqa: E402
import select  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import types  # noqa: E402
from collections.abc import Callable, Mapping, Sequence  # noqa: E402

from helpers import wait_until  # noqa: E402
from typing import Any  # noqa: E402

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from gcs.config import Config, load_config, save_config  # noqa: E402
from gcs.processes.launcher import Child, Stack, free_port, resolve_ports  # noqa: E402


def free_udp_port() -> int:
    """A UDP port free on 127.0.0.1 now."""
    return free_port("udp")


def free_tcp_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    return free_port("tcp")


def write_config_in(
    directory: pathlib.Path,
    overrides: Mapping[str, Any] | None = None,
    *,
    resolve: bool = True,
    name: str = "config.toml",
) -> tuple[Config, pathlib.Path]:
    """The default config with ``overrides`` merged (and free ports), saved as TOML."""
    cfg = load_config(overrides=overrides)
    if resolve:
        cfg = resolve_ports(cfg)
    return cfg, save_config(cfg, directory / name)


def follower(cfg_or_default: Config | None = None, **fields: Any) -> dict[str, Any]:
    """A ``[[team.followers]]`` table: the default follower with ``fields`` changed."""
    from gcs.config import config_to_dict

    base = config_to_dict(cfg_or_default or load_config())["team"]["followers"][0]
    return {**base, **fields}


def mavlink_port(cfg: Config, name: str | None = None) -> int:
    f = next(f for f in cfg.team.followers if name is None or f.name == name)
    return int(f.mavlink.rsplit(":", 1)[1])


class Spawner:
    """Real child processes (a :class:`gcs.processes.launcher.Stack`), reaped on :meth:`close`."""

    def __init__(self, directory: pathlib.Path) -> None:
        self.dir = directory
        self._stack = Stack(directory)

    @property
    def children(self) -> list[Child]:
        return self._stack.children

    def start(self, name: str, argv: Sequence[str], *, ready_text: str, timeout_s: float = 60.0) -> Child:
        return self._stack.start(name, list(argv), ready_text=ready_text, timeout_s=timeout_s)

    def uav(self, config_path: pathlib.Path, name: str = "uav1", *extra: str, timeout_s: float = 60.0) -> Child:
        argv = [sys.executable, "-m", "vehicles_sim", "uav", "--config", str(config_path), "--name", name, *extra]
        return self.start(name, argv, ready_text=f"uav {name} sysid ", timeout_s=timeout_s)

    def uavs(self, config_path: pathlib.Path, names: Sequence[str], *extra: str, timeout_s: float = 60.0) -> list[Child]:
        """Several UAV processes started at once (their start-up overlaps), each ready."""
        children = []
        for name in names:
            argv = [sys.executable, "-m", "vehicles_sim", "uav", "--config", str(config_path), "--name", name, *extra]
            child = Child(name, argv, log_path=self.dir / "logs" / f"{name}.log", ready_text=f"uav {name} sysid ")
            self._stack.children.append(child)
            children.append(child)
        deadline = time.monotonic() + timeout_s
        for child in children:
            while not child.ready.wait(0.05):
                if not child.alive():
                    raise RuntimeError(f"{child.name} exited with {child.proc.returncode}:\n" + "\n".join(child.lines[-20:]))
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{child.name} was not ready after {timeout_s:.0f} s")
        return children

    def close(self) -> None:
        self._stack.stop_all()
        alive = [c.name for c in self._stack.children if c.alive()]
        assert not alive, f"children still alive after stop: {alive}"


class MavClient:
    """A pymavlink ``udpout`` client with exactly one reader thread.

    The reader parses everything, keeps every message by type (with its arrival time),
    and sends the client's HEARTBEAT at 1 Hz; tests wait on it with :meth:`wait` and
    send with :meth:`send` (one lock around pymavlink's sender). Frames from other
    systems are kept too; filter with ``src``.
    """

    def __init__(
        self,
        port: int,
        *,
        source_system: int = 255,
        source_component: int = 190,
        signing_key: bytes | None = None,
        heartbeat: bool = True,
        host: str = "127.0.0.1",
    ) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:{host}:{port}", source_system=source_system, source_component=source_component
        )
        self.mav = self.conn.mav
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=lambda *_: False)
        self._send_lock = threading.Lock()
        self._cond = threading.Condition()
        self.messages: dict[str, collections.deque] = collections.defaultdict(lambda: collections.deque(maxlen=5000))
        self.arrivals: collections.deque = collections.deque(maxlen=50000)
        """Every message in arrival order, as (time, message)."""
        self.bad = 0
        self._heartbeat = heartbeat
        self._stop = threading.Event()
        if heartbeat:
            self.send_heartbeat()  # the server learns our address from our first frame
        self._thread = threading.Thread(target=self._run, name=f"mavclient-{port}", daemon=True)
        self._thread.start()

    # --- lifetime

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()

    def __enter__(self) -> MavClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- sending

    def send(self, msg: Any) -> None:
        with self._send_lock:
            self.mav.send(msg)

    def send_raw(self, data: bytes) -> None:
        with self._send_lock:
            self.conn.write(data)

    def send_heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def command(
        self,
        command: int,
        *params: float,
        target_system: int = 1,
        target_component: int = 1,
        confirmation: int = 0,
        timeout_s: float = 2.0,
    ) -> Any | None:
        """COMMAND_LONG; returns its COMMAND_ACK (None on timeout)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        t0 = time.monotonic()
        self.send(self.mav.command_long_encode(target_system, target_component, command, confirmation, *p))
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout_s=timeout_s, since=t0)

    # --- receiving

    def _run(self) -> None:
        next_hb = time.monotonic() + 1.0
        fd = self.conn.port.fileno()
        while not self._stop.is_set():
            now = time.monotonic()
            if self._heartbeat and now >= next_hb:
                next_hb = now + 1.0
                try:
                    self.send_heartbeat()
                except OSError:
                    pass
            try:
                r, _, _ = select.select([fd], [], [], 0.05)
            except (OSError, ValueError):
                return
            if not r:
                continue
            while True:
                try:
                    m = self.conn.recv_msg()
                except Exception:  # noqa: BLE001 - garbage must not kill the reader
                    self.bad += 1
                    continue
                if m is None:
                    break
                t = m.get_type()
                if t == "BAD_DATA":
                    self.bad += 1
                    continue
                with self._cond:
                    entry = (time.monotonic(), m)
                    self.messages[t].append(entry)
                    self.arrivals.append(entry)
                    self._cond.notify_all()

    def since(self, mtype: str, t0: float, src: int | None = None) -> list[Any]:
        with self._cond:
            items = list(self.messages.get(mtype, ()))
        return [m for t, m in items if t >= t0 and (src is None or m.get_srcSystem() == src)]

    def sequence_gaps(self, src: int, compid: int = 1, since: float = 0.0) -> tuple[int, int]:
        """(frames, missing sequence numbers) of one sender's frames on this link."""
        with self._cond:
            seqs = [m.get_seq() for t, m in self.arrivals
                    if t >= since and m.get_srcSystem() == src and m.get_srcComponent() == compid]
        gaps = sum((b - a - 1) & 0xFF for a, b in zip(seqs, seqs[1:]))
        return len(seqs), gaps

    def latest(self, mtype: str, src: int | None = None) -> Any | None:
        got = self.since(mtype, 0.0, src)
        return got[-1] if got else None

    def wait(
        self,
        mtype: str,
        pred: Callable[[Any], bool] | None = None,
        *,
        timeout_s: float = 5.0,
        since: float | None = None,
        src: int | None = None,
    ) -> Any | None:
        """The first message of ``mtype`` arriving after ``since`` (default: now) that
        satisfies ``pred``; None on timeout."""
        t0 = time.monotonic() if since is None else since
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                for t, m in self.messages.get(mtype, ()):
                    if t >= t0 and (src is None or m.get_srcSystem() == src) and (pred is None or pred(m)):
                        return m
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(min(left, 0.1))


_HELPERS = types.SimpleNamespace(
    free_udp_port=free_udp_port,
    free_tcp_port=free_tcp_port,
    write_config_in=write_config_in,
    follower=follower,
    mavlink_port=mavlink_port,
    wait_until=wait_until,
    MavClient=MavClient,
    Spawner=Spawner,
)


@pytest.fixture(scope="session")
def itest() -> types.SimpleNamespace:
    return _HELPERS


@pytest.fixture
def write_config(tmp_path):
    def _write(overrides=None, *, resolve_ports=True, name="config.toml"):
        return write_config_in(tmp_path, overrides, resolve=resolve_ports, name=name)

    return _write


@pytest.fixture
def spawn(tmp_path):
    s = Spawner(tmp_path)
    try:
        yield s
    finally:
        s.close()


@pytest.fixture(scope="module")
def module_spawn(tmp_path_factory):
    s = Spawner(tmp_path_factory.mktemp("procs"))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def mav_client():
    clients: list[MavClient] = []

    def _connect(port: int, **kw: Any) -> MavClient:
        c = MavClient(port, **kw)
        clients.append(c)
        return c

    try:
        yield _connect
    finally:
        for c in clients:
            c.close()


@pytest.fixture
def reaper():
    """Register a ``tandem`` subprocess; its whole process group is killed at the end if
    it is still running (also when the test failed)."""
    import signal as _signal

    procs = []
    yield procs.append
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, _signal.SIGKILL)
            p.wait()
