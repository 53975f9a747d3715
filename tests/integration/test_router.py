"""`tandem router`: zenoh's own router mode as the hub of a run whose every process is
its client (no tandem process listens on Zenoh), with the run's authentication."""

import queue
import signal
import threading
import time

import pytest
from helpers import finished_run, processes_mentioning, tandem

from gcs.config import load_config
from gcs.processes.launcher import free_port

pytestmark = pytest.mark.timeout(300)


def _lines(p) -> queue.Queue:
    q: queue.Queue = queue.Queue()

    def read():
        for line in p.stdout:
            q.put(line.rstrip("\n"))

    threading.Thread(target=read, daemon=True).start()
    return q


def _wait_line(p, q: queue.Queue, text: str, timeout_s: float) -> str:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and p.poll() is None:
        try:
            line = q.get(timeout=0.2)
        except queue.Empty:
            continue
        if text in line:
            return line
    raise AssertionError(f"no line with {text!r} within {timeout_s} s; exit {p.poll()}, stderr: "
                         f"{p.stderr.read() if p.poll() is not None else ''}")


def test_run_completes_with_every_node_a_client_of_tandem_router(tmp_path, reaper):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router_dir = tmp_path / "router"
    router = tandem("router", "--listen", endpoint, "--out", str(router_dir))
    reaper(router)
    _wait_line(router, _lines(router), "router up", 60)
    clients = router_dir / "config.toml"
    z = load_config(clients).zenoh
    # Every process a client of the router, checked by it against per-run credentials.
    assert (z.mode, z.hub, z.connect, z.node_listen) == ("client", "router", [endpoint], [])
    assert z.security.mode == "usrpwd" and z.security.access_control
    assert (router_dir / "zenoh" / "dictionary.txt").stat().st_mode & 0o077 == 0

    out = tmp_path / "run"
    m = finished_run(reaper, out, "--config", str(clients))
    assert m["completed"] is True and m["failsafes"] == []
    # The run kept the router's endpoint (tandem run did not pick a hub of its own).
    assert load_config(out / "config.toml").zenoh.connect == [endpoint]

    assert router.poll() is None  # the router outlives its clients
    router.send_signal(signal.SIGTERM)
    router.wait(timeout=20)
    assert router.returncode == 0
    time.sleep(0.5)
    assert processes_mentioning(str(out)) == [] and processes_mentioning(str(router_dir)) == []


@pytest.mark.parametrize("endpoint, loopback", [
    ("tcp/127.0.0.1:7447", True), ("udp/[::1]:7447", True), ("tcp/localhost:7447", True),
    ("tcp/0.0.0.0:7447", False), ("tcp/[::]:7447", False), ("tcp/192.168.1.10:7447", False),
    ("tcp/lab-router:7447", False),
])
def test_loopback_endpoints_are_told_apart(endpoint, loopback):
    from gcs.processes.router import is_loopback_endpoint

    assert is_loopback_endpoint(endpoint) is loopback


def test_an_unauthenticated_router_beyond_loopback_is_refused(tmp_path, write_config, reaper):
    _, path = write_config({"zenoh": {"security": {"mode": "none", "access_control": False}}})
    p = tandem("router", "--config", str(path), "--listen", f"tcp/0.0.0.0:{free_port()}", "--out", str(tmp_path / "r"))
    reaper(p)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 2, f"stdout:\n{stdout}\nstderr:\n{stderr}"
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "refusing to listen on tcp/0.0.0.0" in lines[0] and "--insecure" in lines[0]
    assert "router up" not in stdout


@pytest.mark.parametrize("mode", ["none", "per_run", "usrpwd"])
def test_a_router_without_rules_beyond_loopback_needs_insecure(tmp_path, write_config, mode):
    # Unauthenticated (none), or authenticated but unruled (access_control = false): any
    # user, the read-only viewer too, could put drive commands. 192.0.2.1 (TEST-NET-1) is
    # no address of this host: past the refusal, zenoh itself cannot listen there, so
    # nothing binds beyond loopback in this test.
    from gcs.processes.router import serve

    security = {"mode": mode, "access_control": False}
    if mode == "usrpwd":
        (tmp_path / "creds").mkdir()
        security["credentials_dir"] = str(tmp_path / "creds")
    cfg, _ = write_config({"zenoh": {"security": security}})
    listen = [f"tcp/192.0.2.1:{free_port()}"]
    stop = threading.Event()
    stop.set()
    assert serve(cfg, listen=listen, out_dir=tmp_path / "a", stop=stop) == 2
    assert not (tmp_path / "a" / "config.toml").exists()  # refused before anything was written
    assert serve(cfg, listen=listen, out_dir=tmp_path / "b", stop=stop, insecure=True) == 2
    assert (tmp_path / "b" / "config.toml").exists()  # got as far as zenoh's own listen
