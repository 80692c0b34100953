"""``ethiplan sweep --address HOST:PORT`` against a real Ray cluster started on this machine by ``ray start``.

The cluster gets a temp dir of its own; the finally block stops exactly its
processes (those naming that dir or its port) rather than running ``ray
stop``, which would stop every Ray on the machine, other sessions' included.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from sweep_fixtures import SETS, write_spec

from ethiplan.sweep.records import read_records

pytest.importorskip("ray", reason="ray is not installed (pip install 'ethiplan[sweep]')")

ROOT = Path(__file__).resolve().parent.parent
RAY = Path(sys.executable).with_name("ray")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cluster_processes(temp_dir: str, port: int) -> list[int]:
    """The pids of the processes of the cluster started with ``temp_dir`` and ``port``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if temp_dir in cmdline or f":{port} " in cmdline + " ":
            pids.append(int(entry.name))
    return pids


def stop_cluster(temp_dir: str, port: int) -> None:
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 2.0)):
        for pid in cluster_processes(temp_dir, port):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and cluster_processes(temp_dir, port):
            time.sleep(0.2)


@pytest.mark.slow
@pytest.mark.skipif(not RAY.exists() or not Path("/proc").is_dir(), reason="needs the ray command and /proc")
def test_a_sweep_on_a_ray_start_cluster(tmp_path: Path) -> None:
    spec = write_spec(tmp_path)
    port = free_port()
    temp_dir = tempfile.mkdtemp(prefix="ethray-", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "RAY_USAGE_STATS_ENABLED": "0"}
    try:
        subprocess.run([str(RAY), "start", "--head", "--port", str(port), "--node-ip-address", "127.0.0.1",
                        "--num-cpus", "2", "--include-dashboard=false", "--temp-dir", temp_dir],
                       env=env, check=True, capture_output=True, timeout=180)
        out = tmp_path / "out"
        done = subprocess.run([sys.executable, "-m", "ethiplan.cli", "sweep", str(spec), "--seeds", "0-1",
                               "--address", f"127.0.0.1:{port}", "--out", str(out), "--eval-episodes", "5",
                               "--json", *SETS], env=env, cwd=tmp_path, capture_output=True, text=True,
                              timeout=400)
        assert done.returncode == 0, done.stderr
        summary = json.loads(done.stdout)
        assert summary["backend"] == "ray" and summary["address"] == f"127.0.0.1:{port}" and summary["cpus"] == 2
        records = read_records(out / "results.jsonl")
        assert sorted(r["id"] for r in records) == ["tiny/default/seed-0", "tiny/default/seed-1"]
        assert all(r["status"] == "finished" and r["eval"]["episodes"] == 5 for r in records)
        assert summary["groups"][0]["finished"] == 2
    finally:
        stop_cluster(temp_dir, port)
        shutil.rmtree(temp_dir, ignore_errors=True)
    assert cluster_processes(temp_dir, port) == []
