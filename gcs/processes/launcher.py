"""``tandem run`` and ``tandem sim``: start the processes of a team and own their lifetime.

``tandem sim`` starts the simulated vehicles (UGV, mocap, one autopilot per UAV) on the
config's endpoints, for a GCS started separately (``tandem gcs``) or a third-party
station. ``tandem run`` resolves free ports into a run config, starts the vehicles,
then the GCS, waits for the scenario to end and prints its metrics.

No process outlives the launcher: children get SIGTERM (then SIGKILL) when the run
ends, when one of them dies, on Ctrl-C, and — through ``PR_SET_PDEATHSIG`` — even when
the launcher itself is killed.
"""

from __future__ import annotations

import ctypes
import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence

from gcs.config import Config, config_from_dict, config_to_dict, save_config

_PR_SET_PDEATHSIG = 1
_STOP_GRACE_S = 5.0


def free_port(kind: str = "tcp") -> int:
    """A port free on 127.0.0.1 now (the OS picks; we release it for the child)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
    finally:
        s.close()


def resolve_ports(cfg: Config) -> Config:
    """The config with a free Zenoh hub port and a free MAVLink port per UAV."""
    d = config_to_dict(cfg)
    hub = f"tcp/127.0.0.1:{free_port('tcp')}"
    d["zenoh"]["gcs_listen"] = [hub]
    d["zenoh"]["connect"] = [hub]
    d["zenoh"]["node_listen"] = ["tcp/127.0.0.1:0"]
    for f in d["team"]["followers"]:
        f["mavlink"] = f"udp:127.0.0.1:{free_port('udp')}"
    if d["viewer"]["host"] in ("127.0.0.1", "localhost", "::1") and d["viewer"]["port"] == 8080:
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
) -> int:
    """``tandem run``: vehicles, then the GCS; returns the GCS's exit status (0 iff the
    scenario completed), 1 when a vehicle process died."""
    out_dir.mkdir(parents=True, exist_ok=True)
    run_cfg = resolve_ports(cfg)
    cfg_path = save_config(run_cfg, out_dir / "config.toml")
    stop = stop or threading.Event()
    with Stack(out_dir) as stack:
        for name, argv, ready_text in vehicle_commands(cfg_path, run_cfg):
            stack.start(name, argv, ready_text=ready_text)
        gcs_argv = [sys.executable, "-m", "gcs.cli", "gcs", "--config", str(cfg_path), "--out", str(out_dir)]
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
        vehicle_died: Child | None = None
        while gcs.alive():
            if stop.wait(0.1):
                gcs.terminate()
                break
            dead = [c for c in stack.dead() if c is not gcs]
            if dead:
                vehicle_died = dead[0]
                gcs.terminate()
                break
        rc = gcs.reap(30.0)
        stack.children.remove(gcs)
    if vehicle_died is not None:
        print(f"tandem run: {vehicle_died.name} exited with {vehicle_died.proc.returncode}; see {vehicle_died.log_path}",
              file=sys.stderr)
        return 1
    return rc


def print_metrics(out_dir: pathlib.Path) -> dict | None:
    from gcs.cli import metrics_table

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
