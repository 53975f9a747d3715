"""``tandem run`` and ``tandem sim``: start the processes of a team and own their lifetime.

``tandem sim`` starts the simulated vehicles (UGV, mocap, one autopilot per UAV) on the
config's endpoints, for a GCS started separately (``tandem gcs``) or a third-party
station. ``tandem run`` resolves free ports into a run config, starts the vehicles,
then the GCS, waits for the scenario to end and prints its metrics.

The launcher supervises as a lab's safety officer would: it never stops a vehicle that
is still in the air (or a UGV still moving) unless forced. Ctrl-C asks the GCS to land
everything and exit; a second Ctrl-C forces. When a vehicle dies, the GCS's own
failsafes act (the launcher leaves it alone); when the GCS dies, the vehicles are left
running so their own failsafes act, as real ones would, and are stopped once the
watcher (:mod:`gcs.processes.supervisor`) sees every UAV on the ground and the UGV at
rest, or after a bound. No process outlives the launcher: children get SIGTERM (then
SIGKILL) at the end, and — through ``PR_SET_PDEATHSIG`` — even when the launcher itself
is killed.

Exit status of ``tandem run``: 0 when the scenario completed, 1 when it did not (a
failsafe, a stop, a process that died: the line printed says which), 2 for a
configuration error.
"""

from __future__ import annotations

import ctypes
import json
import os
import pathlib
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence

from gcs.adapters.zenoh_security import provision_run_credentials, socket_folder_removed
from gcs.config import Config, config_from_dict, config_to_dict, save_config
from gcs.processes.runtime import normal_child

_PR_SET_PDEATHSIG = 1
_STOP_GRACE_S = 5.0
# After the GCS is gone, how long the vehicles' own failsafes get to bring them down
# (offboard loss + hold + a 1 m landing + auto-disarm) before they are stopped anyway.
_SETTLE_TIMEOUT_S = 30.0


def free_port(kind: str = "tcp") -> int:
    """A port free on 127.0.0.1 now (the OS picks; we release it for the child)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
    finally:
        s.close()


def resolve_ports(cfg: Config, *, keep_viewer_port: bool = False) -> Config:
    """The config with a free Zenoh hub port and a free MAVLink port per UAV."""
    d = config_to_dict(cfg)
    if cfg.zenoh.hub != "router":  # an outside router's endpoint is where it is
        hub = f"tcp/127.0.0.1:{free_port('tcp')}"
        d["zenoh"]["gcs_listen"] = [hub]
        d["zenoh"]["connect"] = [hub]
        d["zenoh"]["node_listen"] = ["tcp/127.0.0.1:0"]
    for f in d["team"]["followers"]:
        f["mavlink"] = f"udp:127.0.0.1:{free_port('udp')}"
    # The simulated car's own endpoint for [ugv] link = ros2 / mavlink (docs/ugv_links.md).
    if cfg.ugv.link == "ros2":
        d["ugv"]["ros2"]["router"] = f"tcp/127.0.0.1:{free_port('tcp')}"
    elif cfg.ugv.link == "mavlink":
        d["ugv"]["mavlink"]["url"] = f"udp:127.0.0.1:{free_port('udp')}"
    if not keep_viewer_port and d["viewer"]["host"] in ("127.0.0.1", "localhost", "::1") and d["viewer"]["port"] == 8080:
        # The default port may be taken (another run, a notebook): pick a free one; a
        # port the user chose is kept.
        d["viewer"]["port"] = free_port("tcp")
    return config_from_dict(d, source="<run config>")


def _die_with_parent() -> None:
    # Linux: the child gets SIGTERM if the launcher dies without cleaning up.
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass
    normal_child()  # its imports and setup never under FIFO; it takes its own [realtime]


class Child:
    """One child process; its output goes to a log file, and a line marks it ready."""

    def __init__(self, name: str, argv: Sequence[str], *, log_path: pathlib.Path, ready_text: str) -> None:
        self.name = name
        self.argv = list(argv)
        self.log_path = log_path
        self.ready_text = ready_text
        self.ready = threading.Event()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._log = open(log_path, "w", encoding="utf-8", buffering=1)
        try:
            self.proc = self._spawn(env)
        except BaseException:
            self._log.close()
            raise
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, name=f"log-{name}", daemon=True)
        self._reader.start()

    def _spawn(self, env: dict[str, str]) -> subprocess.Popen:
        return subprocess.Popen(
            self.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            env=env,
            preexec_fn=_die_with_parent,
            # Own process group: a terminal's Ctrl-C reaches the launcher only, which
            # then stops the children in order (vehicles after the GCS has landed them).
            start_new_session=True,
        )

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._log.write(line)
            self.lines.append(line.rstrip("\n"))
            if self.ready_text in line:
                self.ready.set()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def interrupt(self) -> None:
        """SIGINT, as a terminal's Ctrl-C (a tandem process stops safely on the first)."""
        if self.alive():
            try:
                self.proc.send_signal(signal.SIGINT)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        if self.alive():
            try:
                self.proc.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass

    def reap(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()
        finally:
            self._reader.join(timeout=2.0)
            self._log.close()


class Stack:
    """Children started in order and stopped in reverse; a context manager."""

    def __init__(self, out_dir: pathlib.Path) -> None:
        self.out_dir = out_dir
        (out_dir / "logs").mkdir(parents=True, exist_ok=True)
        self.children: list[Child] = []

    def __enter__(self) -> Stack:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()

    def start(self, name: str, argv: Sequence[str], *, ready_text: str, timeout_s: float = 60.0) -> Child:
        child = Child(name, argv, log_path=self.out_dir / "logs" / f"{name}.log", ready_text=ready_text)
        self.children.append(child)
        t0 = time.monotonic()
        while not child.ready.wait(0.05):
            if not child.alive():
                raise RuntimeError(f"{name} exited with {child.proc.returncode} before it was ready:\n" + "\n".join(child.lines[-20:]))
            if time.monotonic() - t0 > timeout_s:
                raise RuntimeError(f"{name} was not ready after {timeout_s:.0f} s:\n" + "\n".join(child.lines[-20:]))
        return child

    def dead(self) -> list[Child]:
        return [c for c in self.children if not c.alive()]

    def stop_all(self) -> None:
        for c in reversed(self.children):
            c.terminate()
        deadline = time.monotonic() + _STOP_GRACE_S
        for c in reversed(self.children):
            c.reap(max(0.1, deadline - time.monotonic()))

    def pids(self) -> list[int]:
        return [c.pid for c in self.children]


def vehicle_commands(cfg_path: pathlib.Path, cfg: Config) -> list[tuple[str, list[str], str]]:
    py = sys.executable
    cmds = [
        ("ugv", [py, "-m", "vehicles_sim", "ugv", "--config", str(cfg_path)], f"ugv {cfg.ugv.name} up"),
        ("mocap", [py, "-m", "vehicles_sim", "mocap", "--config", str(cfg_path)], "mocap up"),
    ]
    for f in cfg.team.followers:
        cmds.append(
            (f.name, [py, "-m", "vehicles_sim", "uav", "--config", str(cfg_path), "--name", f.name], f"uav {f.name} ")
        )
    return cmds


def run_stack(
    cfg: Config,
    *,
    out_dir: pathlib.Path,
    duration_s: float | None = None,
    viewer: bool = True,
    stop: threading.Event | None = None,
    on_started=None,
    announce: bool = True,
    on_poll=None,
    keep_viewer_port: bool = False,
) -> int:
    """``tandem run``: vehicles, then the GCS; returns 0 iff the scenario completed.

    ``on_poll(stack, watch, now_s)``, when given, runs every poll of the supervision loop
    (fault injection). ``stop`` may be a :class:`~gcs.processes.runtime.StopRequest`:
    its first setting asks the GCS to land and exit, its ``force`` ends everything now.
    """
    from gcs.processes.supervisor import TeamWatch

    out_dir.mkdir(parents=True, exist_ok=True)
    run_cfg = provision_run(resolve_ports(cfg, keep_viewer_port=keep_viewer_port), out_dir)
    # Per-run Zenoh credentials; the hub is our watcher, which outlives the GCS.
    run_cfg = provision_run_credentials(run_cfg, out_dir, hub="supervisor")
    cfg_path = save_config(run_cfg, out_dir / "config.toml")
    gcs_cfg_path = cfg_path
    if hasattr(on_poll, "setup"):
        # Fault injection (gcs/processes/inject.py): a relay may stand between the GCS
        # and a UAV, so the GCS gets a config of its own with that follower at the relay.
        gcs_cfg = on_poll.setup(run_cfg, out_dir)
        if gcs_cfg is not run_cfg:
            gcs_cfg_path = save_config(gcs_cfg, out_dir / "config.gcs.toml")
    stop = stop or threading.Event()
    force = getattr(stop, "force", None) or threading.Event()
    rc = 1
    # The direct socket's private temporary folder (a long run path), if any, goes at the end.
    with socket_folder_removed(run_cfg), Stack(out_dir) as stack, TeamWatch(run_cfg) as watch:
        for name, argv, ready_text in vehicle_commands(cfg_path, run_cfg):
            stack.start(name, argv, ready_text=ready_text)
        gcs_argv = [sys.executable, "-m", "gcs.cli", "gcs", "--config", str(gcs_cfg_path), "--out", str(out_dir)]
        if not viewer:
            gcs_argv.append("--no-viewer")
        if duration_s is not None:
            gcs_argv += ["--duration", str(duration_s)]
        gcs = stack.start("gcs", gcs_argv, ready_text="gcs up")
        for line in gcs.lines:
            if announce and line.startswith("viewer:"):
                print(line, flush=True)
        if on_started is not None:
            on_started(stack)
        asked_stop = asked_force = False
        reported: set[str] = set()
        printed = 0
        while gcs.alive():
            time.sleep(0.02)
            watch.poll()
            now = time.monotonic()
            if on_poll is not None:
                on_poll(stack, watch, now)
            if announce:
                printed = _echo_phases(gcs, printed)
            if stop.is_set() and not asked_stop:
                asked_stop = True
                gcs.interrupt()  # the GCS lands everything, then exits
            if force.is_set() and not asked_force:
                asked_force = True
                gcs.interrupt()  # the second signal: the GCS exits now
            for c in stack.dead():
                if c is not gcs and c.name not in reported:
                    # The run is over, but safely: the GCS's own shutdown lands every UAV
                    # still flying and halts the UGV (its failsafes may already be at it).
                    reported.add(c.name)
                    print(f"tandem run: {c.name} exited with {c.proc.returncode}; see {c.log_path}", file=sys.stderr)
                    if not asked_stop:
                        asked_stop = True
                        gcs.interrupt()
        rc = gcs.reap(30.0)
        if announce:
            _echo_phases(gcs, printed)
        stack.children.remove(gcs)
        if rc not in (0, 1):
            print(f"tandem run: the GCS exited with {rc}; the vehicles' own failsafes act", file=sys.stderr)
        if not force.is_set():
            # Nothing is stopped in the air: wait for the vehicles to be down and at rest.
            deadline = time.monotonic() + _SETTLE_TIMEOUT_S
            while time.monotonic() < deadline and not force.is_set():
                watch.poll()
                now = time.monotonic()
                if on_poll is not None:
                    on_poll(stack, watch, now)
                if watch.safe(_alive(stack)):
                    break
                time.sleep(0.05)
            else:
                if not force.is_set():
                    print(f"tandem run: vehicles not at rest after {_SETTLE_TIMEOUT_S:.0f} s; stopping them",
                          file=sys.stderr)
        if hasattr(on_poll, "finish"):
            on_poll.finish(stack, watch)  # faults.json, measured before the vehicles stop
    dead = [n for n in reported]
    if rc == 0 and dead:
        rc = 1
    return 0 if rc == 0 else 1


def _alive(stack: Stack) -> dict[str, bool]:
    return {c.name: c.alive() for c in stack.children}


def _echo_phases(gcs: Child, printed: int) -> int:
    """``tandem run`` prints the GCS's phase changes and stop messages as they happen."""
    lines = gcs.lines
    for line in lines[printed:]:
        if line.startswith(("gcs: phase", "gcs: failsafe", "gcs: shutdown", "gcs: ")):
            print(line, flush=True)
    return len(lines)


def provision_run(cfg: Config, out_dir: pathlib.Path) -> Config:
    """Per-run secrets for a simulated stack: a MAVLink 2 signing key (a file, mode 0600)
    when the config has none, so a stranger on the network can neither command a UAV
    nor replay what the GCS sent."""
    d = config_to_dict(cfg)
    m = d["mavlink"]
    if not m["signing_key_hex"] and not m.get("signing_key_file"):
        key_path = out_dir / "mavlink_signing.key"
        fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(secrets.token_hex(32) + "\n")
        m["signing_key_file"] = str(key_path.resolve())
    return config_from_dict(d, source="<run config>")


def print_metrics(out_dir: pathlib.Path) -> dict | None:
    from gcs.core.metrics import metrics_table

    path = out_dir / "metrics.json"
    if not path.exists():
        print(f"tandem run: no metrics written ({path})", file=sys.stderr)
        return None
    metrics = json.loads(path.read_text())
    for group in ("ugv", "uav"):
        for k, v in metrics[group].items():
            if v is None:
                metrics[group][k] = float("nan")
    print(metrics_table(metrics))
    print(f"run folder: {out_dir}")
    return metrics


def run_vehicles(cfg_path: pathlib.Path | None, cfg: Config, *, out_dir: pathlib.Path, stop: threading.Event) -> int:
    """``tandem sim``: the simulated vehicles on the config's own endpoints, until stopped."""
    secured = provision_run_credentials(cfg, out_dir)  # per-run Zenoh credentials: the run's config names them
    if secured is not cfg:
        cfg, cfg_path = secured, None
        print(f"zenoh credentials in {out_dir / 'zenoh'}; a GCS joins with --config {out_dir / 'config.toml'}", flush=True)
    path = cfg_path or save_config(cfg, out_dir / "config.toml")
    with Stack(out_dir) as stack:
        for name, argv, ready_text in vehicle_commands(pathlib.Path(path), cfg):
            stack.start(name, argv, ready_text=ready_text)
        print(f"vehicles up: zenoh {', '.join(cfg.zenoh.connect)}; "
              + "; ".join(f"{f.name} sysid {f.sysid} at {f.mavlink}" for f in cfg.team.followers), flush=True)
        while not stop.wait(0.2):
            dead = stack.dead()
            if dead:
                print(f"tandem sim: {dead[0].name} exited with {dead[0].proc.returncode}; see {dead[0].log_path}",
                      file=sys.stderr)
                return 1
    return 0
