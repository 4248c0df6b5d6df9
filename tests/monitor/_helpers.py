"""Shared by the monitoring tests: the recording's constants and small readers of a store."""

from __future__ import annotations

import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from optivib.config import MeasureConfig, ScaleConfig, TargetConfig

FPS = 50.0
SCALE = 0.5  # mm/px
F_HZ = (2.0, 3.1)
HERE = Path(__file__).resolve().parent


def _samples(store, run_id=None):
    db = sqlite3.connect(store)
    q = "SELECT frame, dx_px, dy_px, sigma_px, dy_mm, valid, t_s, t_utc, latency_s FROM samples"
    rows = db.execute(q + ("" if run_id is None else f" WHERE run_id = {int(run_id)}") + " ORDER BY frame").fetchall()
    db.close()
    return np.array(rows, dtype=float).reshape(-1, 9)


def _query(store, sql, params=()):
    db = sqlite3.connect(store)
    try:
        return db.execute(sql, params).fetchall()
    finally:
        db.close()


def _free_port(kind=socket.SOCK_DGRAM):
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config():
    return MeasureConfig(target=TargetConfig(board=(3, 3)), scale=ScaleConfig(mm_per_px=SCALE))


def send_when_listening(npy, url: str, start_receiver, listen_s: float = 1.0) -> None:
    """Start the sender of ``npy`` to ``url``, wait until it is warm (Python and x264 loaded), then call
    ``start_receiver()``, give it ``listen_s`` to listen, and let the sender go; return when it has sent
    everything.  A receiver's idle clock then starts when the camera is ready: on a loaded machine the
    sender's start-up alone outlasted a 1.5 s idle stop, and the monitor stopped before any frame."""
    sender = subprocess.Popen(sender_cmd(npy, url, wait_for_go=True), stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert sender.stdout.readline().strip() == "ready", sender.stderr.read()
        start_receiver()
        time.sleep(listen_s)
        sender.stdin.write("go\n")
        sender.stdin.flush()
        _, err = sender.communicate(timeout=60)
    finally:
        if sender.poll() is None:
            sender.kill()
    assert sender.returncode == 0, err


def sender_cmd(npy, url: str, *, wait_for_go: bool = False) -> list[str]:
    """The command of a real camera-like sender (``_sender.py``): the frames of ``npy`` to ``url`` at ``FPS``
    (``wait_for_go``: it prints ``ready`` once warm and starts on a line on its stdin)."""
    return [sys.executable, str(HERE / "_sender.py"), str(npy), url, "--fps", str(FPS)] + (
        ["--wait-for-go"] if wait_for_go else [])
