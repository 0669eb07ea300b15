"""Server processes on loopback: start, wait until ready, SIGKILL or stop; RSS via /proc."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

from cloudvision_vps.localserver import HOST, free_port, start_process

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]

KEYS = {
    "robot": "rel-robot-key-7f3a9c1e5b2d4f60",
    "scout": "rel-scout-key-0c8e6a4b2f1d3e59",
    "admin": "rel-admin-key-5d2b8f0a6c4e1a37",
}
API_KEYS = {key: role for role, key in KEYS.items()}


def rss_bytes(pid: int) -> int:
    """Resident set size of process ``pid`` (VmRSS of /proc/<pid>/status), in bytes."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"/proc/{pid}/status has no VmRSS line")


class ServerProcess:
    """One ``serve.py`` process on a free loopback port with its own store folder.

    Use as a context manager (the process is always killed on exit). Its output (stdout and
    stderr: the server log) goes to a file, read back by ``log_text``.
    """

    def __init__(self, store: Path, *, env: dict | None = None, localize_delay_ms: float = 0,
                 prepare_delay_s: float = 0, engine: dict | None = None):
        self.store = Path(store)
        self.prepare_delay_s = prepare_delay_s
        self.port = free_port()
        self.base_url = f"http://{HOST}:{self.port}"
        self.env = {
            **os.environ, "CLOUDVISION_STORE_DIR": str(self.store),
            "CLOUDVISION_API_KEYS": json.dumps(API_KEYS), "OMP_NUM_THREADS": "1",
            "CLOUDVISION_ENGINE": json.dumps(engine or {"num_threads": 1}),
            **(env or {}),
        }
        self.cmd = [sys.executable, str(HERE / "serve.py"), str(self.port),
                    "--localize-delay-ms", str(localize_delay_ms),
                    "--prepare-delay-s", str(prepare_delay_s)]
        fd, name = tempfile.mkstemp(prefix="cloudvision-server-", suffix=".log")
        os.close(fd)
        self.log_path = Path(name)
        self.proc: subprocess.Popen | None = None

    # ---------------------------------------------------------------- lifetime
    def start(self, timeout: float = 60.0) -> "ServerProcess":
        self.proc = start_process(self.cmd, self.base_url, self.log_path, timeout,
                                  interval_s=0.05, env=self.env, cwd=REPO)
        return self

    def restart(self, timeout: float = 60.0) -> "ServerProcess":
        """Start again on the same store (a new port may be needed if the old one lingers)."""
        self.kill()
        self.port = free_port()
        self.base_url = f"http://{HOST}:{self.port}"
        self.cmd[2] = str(self.port)
        return self.start(timeout)

    def kill(self) -> None:
        """SIGKILL (no cleanup of any kind runs in the server) and reap."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self, timeout: float = 15.0) -> int | None:
        """SIGTERM (graceful), SIGKILL after ``timeout``; -> the exit status."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        return self.proc.returncode

    @property
    def pid(self) -> int:
        assert self.proc is not None, "server not started"
        return self.proc.pid

    def rss(self) -> int:
        return rss_bytes(self.pid)

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace")

    def tail(self, n: int = 3000) -> str:
        return self.log_text()[-n:]

    def __enter__(self) -> "ServerProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.kill()
        self.log_path.unlink(missing_ok=True)


def headers(role: str | None) -> dict:
    return {"Authorization": f"Bearer {KEYS[role]}"} if role else {}


def store_check(store: Path, fix: bool = False, timeout: float = 60.0) -> tuple[int, str]:
    """Run ``cloudvision store check [--fix]`` on ``store`` -> (exit status, output)."""
    cmd = [sys.executable, "-m", "cloudvision_vps.cli.main", "store", "check", "--store", str(store)]
    if fix:
        cmd.append("--fix")
    env = {k: v for k, v in os.environ.items() if not k.startswith("CLOUDVISION_")}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    return r.returncode, r.stdout + r.stderr
