"""Bad environments get one clear line, not a traceback."""

import re
import socket
import subprocess
import sys

from gcs.config import DEFAULT_CONFIG_PATH


def test_gcs_with_its_zenoh_port_in_use_names_the_key(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        text = re.sub(r'gcs_listen = \["tcp/127.0.0.1:\d+"\]', f'gcs_listen = ["tcp/127.0.0.1:{port}"]',
                      DEFAULT_CONFIG_PATH.read_text())
        cfg = tmp_path / "c.toml"
        cfg.write_text(text)
        p = subprocess.run([sys.executable, "-m", "gcs.cli", "gcs", "--no-viewer", "--config", str(cfg),
                            "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert f"cannot open zenoh.gcs_listen tcp/127.0.0.1:{port}" in p.stderr
