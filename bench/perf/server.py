"""A real CloudVision server for the benchmark: uvicorn in a subprocess on 127.0.0.1.

The listening socket is bound here and handed to the child (``serve_app.py FD``), so the
port is free by construction; API keys are generated per run. Engine options and server settings go in
through the environment (``CLOUDVISION_ENGINE``, ``CLOUDVISION_LOCALIZE_WORKERS``, ...).
"""
from __future__ import annotations

import json
import logging
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cloudvision_vps.localserver import listen_socket, log_tail, stop_process, wait_ready

log = logging.getLogger(__name__)


class BenchServer:
    """Use as a context manager; the process and its temporary store are always removed."""

    def __init__(self, engine: dict | None = None, settings: dict | None = None,
                 timeout_s: float = 300.0, memo: bool = False):
        self.engine = dict(engine or {})
        self.settings = dict(settings or {})
        self.timeout_s = timeout_s
        self.memo = memo  # serve_app.py --memo: repeated images skip the engine (HTTP overhead)
        self.keys = {"admin": "bench-admin-" + secrets.token_hex(16),
                     "robot": "bench-robot-" + secrets.token_hex(16)}
        self.proc: subprocess.Popen | None = None
        self.replicas: list = []
        self.sock: socket.socket | None = None
        self.url = ""
        self.store = Path(tempfile.mkdtemp(prefix="cv-bench-store-"))
        self.log_path = self.store.parent / f"{self.store.name}.log"

    def __enter__(self) -> "BenchServer":
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def start(self) -> None:
        sock = listen_socket()
        self.url = f"http://127.0.0.1:{sock.getsockname()[1]}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("CLOUDVISION_")}
        env.update(CLOUDVISION_STORE_DIR=str(self.store),
                   CLOUDVISION_API_KEYS=json.dumps({v: k for k, v in self.keys.items()}),
                   CLOUDVISION_ENGINE=json.dumps(self.engine))
        env.update({f"CLOUDVISION_{k.upper()}": str(v) for k, v in self.settings.items()})
        env.setdefault("OMP_NUM_THREADS", "1")
        self.sock, self.env = sock, env  # kept open for replicas on the same socket
        self.proc = self._spawn(self.log_path, "warning")
        self._wait_ready()

    def _spawn(self, log_path: Path, log_level: str) -> subprocess.Popen:
        # not ``uvicorn --fd``: it loses TCP_NODELAY (+40 ms per request; see serve_app.py)
        cmd = [sys.executable, str(Path(__file__).resolve().parent / "serve_app.py"),
               str(self.sock.fileno()), "--log-level", log_level] + (["--memo"] if self.memo else [])
        with open(log_path, "ab") as logf:
            return subprocess.Popen(cmd, env=self.env, stdout=logf, stderr=subprocess.STDOUT,
                                    pass_fds=(self.sock.fileno(),), start_new_session=True)

    def add_replica(self) -> int:
        """Another server process on the same listening socket and store (the kernel spreads
        new connections over the processes that accept, like ``uvicorn --workers``); it
        loads the maps already ingested. -> its pid once it serves."""
        log_path = self.store.parent / f"{self.store.name}.replica{len(self.replicas)}.log"
        proc = self._spawn(log_path, "info")
        self.replicas.append((proc, log_path))
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"replica exited: {log_path.read_text(errors='replace')[-2000:]}")
            if "Application startup complete" in log_path.read_text(errors="replace"):
                return proc.pid
            time.sleep(0.2)
        raise RuntimeError(f"replica not ready after {self.timeout_s:g} s")

    def _wait_ready(self) -> None:
        wait_ready(self.proc, self.url, self.timeout_s, self.log_tail)

    def log_tail(self, lines: int = 30) -> str:
        return log_tail(self.log_path, lines)

    def client(self, role: str = "robot", timeout: float = 120.0):
        from cloudvision_vps.client import Client

        return Client(self.url, self.keys[role], timeout=timeout, retries=0)

    def upload(self, map_dir: Path, name: str, timeout_s: float = 3600.0) -> tuple[str, float]:
        """Upload a map folder and wait for its ingest -> (map_id, seconds from the start of
        the upload to the job's success)."""
        t0 = time.perf_counter()
        with self.client("admin") as admin:
            job = admin.upload_map(map_dir, name=name)
            job = admin.wait_for_job(job, timeout=timeout_s, poll=0.2)
        return job.map_id, time.perf_counter() - t0

    def close(self) -> None:
        for proc in [self.proc] + [p for p, _ in self.replicas]:
            stop_process(proc)
        if self.sock is not None:
            self.sock.close()
        shutil.rmtree(self.store, ignore_errors=True)
        for path in [self.log_path] + [lp for _, lp in self.replicas]:
            try:
                path.unlink()
            except OSError:
                pass
