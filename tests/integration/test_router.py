"""`tandem router`: zenoh's own router mode as the hub of a run whose every process is
its client (no tandem process listens on Zenoh), with the run's authentication."""

import json
import queue
import signal
import threading
import time

import pytest
from helpers import processes_mentioning, tandem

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
    run = tandem("run", "--no-viewer", "--config", str(clients), "--out", str(out))
    reaper(run)
    stdout, stderr = run.communicate(timeout=240)
    assert run.returncode == 0, f"stdout:\n{stdout}\nstderr:\n{stderr}"
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is True and m["failsafes"] == []
    # The run kept the router's endpoint (tandem run did not pick a hub of its own).
    assert load_config(out / "config.toml").zenoh.connect == [endpoint]

    assert router.poll() is None  # the router outlives its clients
    router.send_signal(signal.SIGTERM)
    router.wait(timeout=20)
    assert router.returncode == 0
    time.sleep(0.5)
    assert processes_mentioning(str(out)) == [] and processes_mentioning(str(router_dir)) == []
