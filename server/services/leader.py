"""Which server process runs ingest jobs, when several share one embedded store.

With ``cloudvision serve --workers N`` (or several servers on one store folder) every process
accepts uploads, but exactly one, the *leader*, runs ingest jobs and the start-up recovery
(resume or fail unfinished jobs, fail orphan maps, clear staging). The leader is elected by an
exclusive ``fcntl.flock`` on a file in the store folder, held for the process lifetime: the
kernel releases it when the process dies (even by SIGKILL), and the next process to poll takes
it over, runs the recovery (which re-runs the dead leader's jobs from their uploads) and goes
on picking up the jobs queued by the others.

``JobCoordinator`` is that poll loop (a daemon thread, every ``poll_s``): a follower tries the
lock; the leader picks up queued jobs it does not know yet (uploads taken by other processes).
Stores that coordinate jobs by leases (``leader_lock_path() is None``, the cloud store) need
none of this: every process runs its own jobs, as separate replicas do.
"""
from __future__ import annotations

import fcntl
import logging
import os
import threading
from pathlib import Path
from typing import Callable

logger = logging.getLogger(__name__)


class LeaderLock:
    """An exclusive, non-blocking ``flock`` on ``path``, held until ``release`` or exit."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def try_acquire(self) -> bool:
        """Take the lock if no other process holds it -> True when this process holds it."""
        if self._fd is not None:
            return True
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())  # for people: who leads (the lock decides)
        self._fd = fd
        return True

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)  # closing the only descriptor releases the flock


class JobCoordinator:
    """Elects this process leader when it can and keeps the leader fed with queued jobs.

    ``on_elected`` runs once, in the coordinator's thread, when this process becomes leader
    (the start-up recovery); ``poll_queued`` runs on every later tick while it leads."""

    def __init__(self, lock: LeaderLock, on_elected: Callable[[], None],
                 poll_queued: Callable[[], int], poll_s: float = 0.5):
        self.lock = lock
        self.on_elected = on_elected
        self.poll_queued = poll_queued
        self.poll_s = float(poll_s)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def is_leader(self) -> bool:
        return self.lock.held

    def start(self) -> None:
        """Try once now (so a lone server runs its recovery before it is ready), then poll."""
        self.tick()
        self._thread = threading.Thread(target=self._loop, name="job-coordinator", daemon=True)
        self._thread.start()

    def tick(self) -> None:
        if not self.lock.held:
            if not self.lock.try_acquire():
                return
            logger.info("process %d leads the store %s: it runs the ingest jobs",
                        os.getpid(), self.lock.path.parent)
            self.on_elected()
        n = self.poll_queued()
        if n:
            logger.info("picked up %d job(s) queued by other processes", n)

    def _loop(self) -> None:
        while not self._stop.wait(self.poll_s):
            try:
                self.tick()
            except Exception:  # noqa: BLE001 - a store hiccup must not end the loop
                logger.exception("job coordinator tick failed; retrying")

    def stop(self) -> None:
        """Stop polling (the lead is kept: ``resign`` once the ingest pool has drained)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def resign(self) -> None:
        self.stop()
        self.lock.release()
