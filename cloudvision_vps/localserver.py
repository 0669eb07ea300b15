"""A real server on loopback in a subprocess, and the process helpers around it.

``LocalServer`` (``uvicorn cloudvision_vps.server.app:create_app`` on a port bound here),
``start_process`` (any server command, its output to a log file, until ready), ``wait_ready``
(poll ``/readyz`` until 200, failing early with the log if the process exits), ``log_tail``,
``stop_process`` (SIGTERM, then SIGKILL), ``free_port`` and ``listen_socket`` (loopback).
Used by ``cloudvision demo``, by the tests that need a real server (tests/server/,
tests/client/, tests/deploy/) and by the benches (bench/perf/, bench/reliability/). Top layer (docs/ARCHITECTURE.md): it starts the server as a
program, importing nothing of it.
"""
from __future__ import annotations

import json
import os
import secrets
import socket
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["HOST", "LocalServer", "free_port", "listen_socket", "log_tail", "start_process",
           "stop_process", "wait_ready"]

HOST = "127.0.0.1"  # loopback only


def free_port(host: str = HOST) -> int:
    """A port nothing listens on at the moment (bound and released: another process may take
    it before the caller does; ``listen_socket`` has no such race)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def listen_socket(host: str = HOST, backlog: int = 128) -> socket.socket:
    """A listening TCP socket on a free loopback port, to hand to a server process
    (``pass_fds``). TCP_NODELAY is set on it: accepted sockets inherit it (Linux), which saves
    Nagle's ~40 ms on every response of a server that does not set it itself (``uvicorn
    --fd`` treats the socket as a Unix socket and never does)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.bind((host, 0))
    sock.listen(backlog)
    return sock


def start_process(cmd: list[str], url: str, log_path: Path, timeout_s: float,
                  interval_s: float = 0.2, **popen_kw) -> subprocess.Popen:
    """``cmd`` in a subprocess, its stdout and stderr appended to ``log_path``, until
    ``url/readyz`` answers 200 (``wait_ready``); stopped again if it does not."""
    with open(log_path, "ab") as logf:
        proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, **popen_kw)
    try:
        wait_ready(proc, url, timeout_s, lambda: log_tail(log_path), interval_s)
    except BaseException:
        stop_process(proc)
        raise
    return proc


class LocalServer:
    """``uvicorn cloudvision_vps.server.app:create_app`` in a subprocess on a loopback port.

    The listening socket is bound here and handed over (``--fd``), so the port is free by
    construction. Keys are generated per run and passed as ``CLOUDVISION_API_KEYS``.
    """

    def __init__(self, store_dir: Path, log_path: Path, timeout_s: float = 180.0):
        self.store_dir, self.log_path, self.timeout_s = store_dir, log_path, timeout_s
        self.keys = {"admin": "demo-admin-" + secrets.token_hex(16),
                     "robot": "demo-robot-" + secrets.token_hex(16)}
        self.proc: subprocess.Popen | None = None
        self.url = ""

    def start(self) -> "LocalServer":
        sock = listen_socket()  # TCP_NODELAY on the listener: uvicorn --fd never sets it
        self.url = f"http://127.0.0.1:{sock.getsockname()[1]}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("CLOUDVISION_")}
        env.update(CLOUDVISION_STORE_DIR=str(self.store_dir),
                   CLOUDVISION_API_KEYS=json.dumps({v: k for k, v in self.keys.items()}))
        env.setdefault("OMP_NUM_THREADS", "2")
        cmd = [sys.executable, "-m", "uvicorn", "cloudvision_vps.server.app:create_app", "--factory",
               "--fd", str(sock.fileno()), "--log-level", "warning", "--no-access-log"]
        with open(self.log_path, "ab") as logf:
            self.proc = subprocess.Popen(cmd, env=env, stdout=logf, stderr=subprocess.STDOUT,
                                         pass_fds=(sock.fileno(),), start_new_session=True)
        sock.close()  # the child holds its own copy
        try:
            self._wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_ready(self) -> None:
        wait_ready(self.proc, self.url, self.timeout_s, self.log_tail)

    def log_tail(self, lines: int = 30) -> str:
        return log_tail(self.log_path, lines)

    def stop(self) -> None:
        stop_process(self.proc)


def wait_ready(proc: subprocess.Popen, url: str, timeout_s: float, tail,
               interval_s: float = 0.2) -> None:
    """Poll ``url/readyz`` every ``interval_s`` until 200; raise RuntimeError with ``tail()``
    (the server log) if ``proc`` exits first or ``timeout_s`` passes."""
    import httpx

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with code {proc.returncode} during "
                               f"start-up:\n{tail()}")
        try:
            if httpx.get(f"{url}/readyz", timeout=2.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(interval_s)
    raise RuntimeError(f"server not ready after {timeout_s:g} s:\n{tail()}")


def log_tail(path: Path, lines: int = 30) -> str:
    """The last ``lines`` lines of a log file (a placeholder if it cannot be read)."""
    try:
        return "\n".join(Path(path).read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no server log)"


def stop_process(proc: subprocess.Popen | None) -> None:
    """SIGTERM, then SIGKILL after 15 s; nothing if it has already ended."""
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)
