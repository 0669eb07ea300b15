"""Map uploads: the quick archive check, ``Idempotency-Key`` records and resumable upload
sessions. Used by ``POST /v1/maps`` (one stream) and ``/v1/uploads`` (parts + commit).

- ``check_archive``: before a job is made, the body must be a ZIP whose central directory
  reads and that holds a ``manifest.json`` that parses as a JSON object; anything else is
  refused at once (422 ``invalid_map_archive``). The full verification (entry names, sizes,
  checksums) stays in the ingest job.
- Idempotency: a key (1-255 printable ASCII characters) is scoped to the API key that sent it
  and kept 24 h. The same key with the same body (SHA-256 and size) answers with the map and
  job of the first request (``Idempotent-Replayed: true``); with another body, 409
  ``idempotency_key_reused``; while the first request is still being accepted, 409
  ``idempotency_key_in_use``. Records are files (``<store>/idempotency/``), claimed with
  ``O_EXCL`` so two processes of one store agree.
- Resumable sessions (``<store>/resumable/<id>.json`` + ``<id>.part``): the part file's size
  is the offset; bytes that arrived before a connection broke are kept, so a client asks for
  the offset and sends the rest. Sessions are local to the server's disk (a replicated
  deployment routes an upload's requests to one replica) and expire after 24 h.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import secrets
import threading
import time
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

from cloudvision_vps.mapstore.format.atomic import file_sha256  # noqa: F401 - the routes take it from here

from ..core.errors import ApiError

logger = logging.getLogger(__name__)
KEEP_S = 24 * 3600
MAX_MANIFEST_BYTES = 1 << 20
MAX_KEY_LENGTH = 255


# ----------------------------------------------------------------------------- the archive
def check_archive(path: Path) -> None:
    """ApiError 422 unless ``path`` is a ZIP (central directory readable) with a
    manifest.json that is a JSON object."""
    from cloudvision_vps.mapstore.format.layout import MANIFEST

    def refuse(why: str) -> ApiError:
        return ApiError(422, "invalid_map_archive",
                        f"the body is not a readable map archive: {why} (docs/map-format.md)")

    try:
        with zipfile.ZipFile(path) as zf:
            try:
                info = zf.getinfo(MANIFEST)
            except KeyError:
                raise refuse(f"no {MANIFEST} in the ZIP") from None
            if info.file_size > MAX_MANIFEST_BYTES:
                raise refuse(f"{MANIFEST} is larger than {MAX_MANIFEST_BYTES} bytes")
            try:
                manifest = json.loads(zf.read(info))
            except (zipfile.BadZipFile, ValueError, UnicodeDecodeError, NotImplementedError,
                    RuntimeError, OSError, EOFError) as exc:  # RecursionError: too deep
                raise refuse(f"{MANIFEST} does not read as JSON ({type(exc).__name__})") from None
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError):
        raise refuse("not a ZIP file (no readable central directory)") from None
    if not isinstance(manifest, dict):
        raise refuse(f"{MANIFEST} is not a JSON object")


# ----------------------------------------------------------------------------- idempotency
def check_idempotency_key(key: str | None) -> str | None:
    if key is None:
        return None
    if not 0 < len(key) <= MAX_KEY_LENGTH or not all(33 <= ord(c) < 127 for c in key):
        raise ApiError(400, "bad_request", f"Idempotency-Key must be 1-{MAX_KEY_LENGTH} printable "
                                           "ASCII characters without spaces")
    return key


@dataclass
class IdemRecord:
    sha256: str
    size: int
    created_at: float
    map_id: str = ""
    job_id: str = ""


class IdempotencyRecords:
    def __init__(self, folder: Path):
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)

    def _path(self, owner: str, key: str) -> Path:
        return self.folder / (hashlib.sha256(f"{owner}\0{key}".encode()).hexdigest() + ".json")

    def get(self, owner: str, key: str) -> IdemRecord | None:
        path = self._path(owner, key)
        try:
            rec = IdemRecord(**json.loads(path.read_text()))
        except FileNotFoundError:
            return None
        except (ValueError, TypeError, OSError):  # a torn record: treat as absent
            path.unlink(missing_ok=True)
            return None
        if time.time() - rec.created_at > KEEP_S:
            path.unlink(missing_ok=True)
            return None
        return rec

    def claim(self, owner: str, key: str, sha256: str, size: int) -> IdemRecord | None:
        """Claim the key for this body -> None when claimed now, else the existing record."""
        path = self._path(owner, key)
        for _ in range(2):
            existing = self.get(owner, key)
            if existing is not None:
                return existing
            rec = IdemRecord(sha256=sha256, size=size, created_at=time.time())
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            except FileExistsError:
                continue  # claimed in between: read it
            with os.fdopen(fd, "w") as f:
                json.dump(asdict(rec), f)
            return None
        return self.get(owner, key)

    def complete(self, owner: str, key: str, rec: IdemRecord) -> None:
        path = self._path(owner, key)
        tmp = path.with_suffix(f".{secrets.token_hex(4)}.tmp")
        tmp.write_text(json.dumps(asdict(rec)))
        os.replace(tmp, path)

    def release(self, owner: str, key: str) -> None:
        self._path(owner, key).unlink(missing_ok=True)


# ----------------------------------------------------------------------------- resumable
@dataclass
class Session:
    upload_id: str
    owner: str
    length: int
    name: str
    created_at: float
    map_id: str = ""   # set once committed: a repeated commit answers the same
    job_id: str = ""


class ResumableUploads:
    def __init__(self, folder: Path):
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        self._busy: set[str] = set()
        self._lock = threading.Lock()

    def part_path(self, upload_id: str) -> Path:
        return self.folder / f"{upload_id}.part"

    def _meta(self, upload_id: str) -> Path:
        return self.folder / f"{upload_id}.json"

    def create(self, owner: str, length: int, name: str) -> Session:
        self.expire()
        s = Session(upload_id=secrets.token_hex(16), owner=owner, length=int(length), name=name,
                    created_at=time.time())
        self.part_path(s.upload_id).touch()
        self.save(s)
        return s

    def save(self, s: Session) -> None:
        tmp = self._meta(s.upload_id).with_suffix(".tmp")
        tmp.write_text(json.dumps(asdict(s)))
        os.replace(tmp, self._meta(s.upload_id))

    def get(self, upload_id: str, owner: str) -> Session:
        """The session, or 404 (unknown, expired, or another key's)."""
        missing = ApiError(404, "upload_not_found", f"upload {upload_id} not found (expired?)")
        if not (len(upload_id) == 32 and all(c in "0123456789abcdef" for c in upload_id)):
            raise missing
        try:
            s = Session(**json.loads(self._meta(upload_id).read_text()))
        except (FileNotFoundError, ValueError, TypeError):
            raise missing from None
        if s.owner != owner or time.time() - s.created_at > KEEP_S:
            raise missing
        return s

    def offset(self, s: Session) -> int:
        try:
            return self.part_path(s.upload_id).stat().st_size
        except FileNotFoundError:
            return 0 if not s.map_id else s.length

    def acquire(self, upload_id: str) -> None:
        """One PATCH at a time per upload (409 ``upload_busy`` otherwise)."""
        with self._lock:
            if upload_id in self._busy:
                raise ApiError(409, "upload_busy", "another request is writing this upload")
            self._busy.add(upload_id)

    def release(self, upload_id: str) -> None:
        with self._lock:
            self._busy.discard(upload_id)

    def delete(self, upload_id: str) -> None:
        self.part_path(upload_id).unlink(missing_ok=True)
        self._meta(upload_id).unlink(missing_ok=True)

    def expire(self) -> int:
        now, n = time.time(), 0
        for meta in self.folder.glob("*.json"):
            try:
                old = now - json.loads(meta.read_text())["created_at"] > KEEP_S
            except (OSError, ValueError, KeyError, TypeError):
                old = now - meta.stat().st_mtime > KEEP_S
            if old:
                self.delete(meta.stem)
                n += 1
        return n


# ----------------------------------------------------------------------------- accepting
@dataclass
class Accepted:
    job: object       # JobRecord
    map_id: str
    replayed: bool


def uploads_of(services) -> tuple[IdempotencyRecords, ResumableUploads]:
    """The app's records and sessions, next to the store's upload folder."""
    got = services.extra.get("uploads")
    if got is None:
        base = Path(services.store.uploads_dir).parent
        got = services.extra["uploads"] = (IdempotencyRecords(base / "idempotency"),
                                           ResumableUploads(base / "resumable"))
    return got


def precheck_key(services, owner: str, key: str | None, size: int | None) -> None:
    """Before reading a body: 409 when the key is known with another size."""
    if key is None or size is None:
        return
    rec = uploads_of(services)[0].get(owner, key)
    if rec is not None and rec.size != size:
        raise _reused()


def _reused() -> ApiError:
    return ApiError(409, "idempotency_key_reused",
                    "this Idempotency-Key was used with another body; use a new key per map")


def accept(services, owner: str, path: Path, size: int, sha256: str, name: str,
           key: str | None) -> Accepted:
    """Check the archive, honour the key, submit the ingest job (blocking: run in a thread).
    ``path`` becomes the job's upload when a job is submitted; otherwise it is deleted."""
    submitted = False
    try:
        check_archive(path)
        records = uploads_of(services)[0]
        if key is not None:
            existing = records.claim(owner, key, sha256, size)
            if existing is not None:
                if (existing.sha256, existing.size) != (sha256, size):
                    raise _reused()
                if not existing.job_id:
                    raise ApiError(409, "idempotency_key_in_use",
                                   "a request with this Idempotency-Key is being accepted; retry",
                                   {"Retry-After": "1"})
                path.unlink(missing_ok=True)
                return Accepted(services.store.get_job(existing.job_id), existing.map_id, True)
        try:
            job = services.ingest.submit(path, name)
            submitted = True
        except BaseException:
            if key is not None:
                records.release(owner, key)
            raise
        if key is not None:
            records.complete(owner, key, IdemRecord(sha256=sha256, size=size, created_at=time.time(),
                                                    map_id=job.map_id, job_id=job.job_id))
        return Accepted(job, job.map_id, False)
    except BaseException:
        if not submitted:
            path.unlink(missing_ok=True)
        raise
