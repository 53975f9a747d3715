"""`--viewer-host` / `--viewer-port` on `tandem run` (and `tandem gcs`) override the config."""

import os
import signal
import socket
import subprocess
import sys
import urllib.request

import pytest
from helpers import wait_until

pytestmark = pytest.mark.timeout(120)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_run_serves_the_viewer_on_the_port_asked(tmp_path):
    port = _free_port()
    out = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "run", "--viewer-host", "127.0.0.1", "--viewer-port", str(port),
         "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )
    try:
        lines = []

        def viewer_line():
            line = p.stdout.readline()
            lines.append(line)
            return line.startswith("viewer:") and line or (p.poll() is not None and "exited")

        got = wait_until(viewer_line, 60, "the viewer line")
        assert got == f"viewer: http://127.0.0.1:{port}\n", lines
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read(2000).lower()
        assert f"port = {port}" in (out / "config.toml").read_text()  # the run config kept it
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)  # a safe stop: nothing is in the air yet, or it lands
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    assert p.returncode == 1  # stopped: not completed


def test_gcs_rejects_a_bad_viewer_port_as_a_config_error(tmp_path):
    p = subprocess.run([sys.executable, "-m", "gcs.cli", "gcs", "--viewer-port", "70000", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "viewer.port" in p.stderr and p.stderr.count("\n") == 1
