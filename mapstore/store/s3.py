"""Map files in S3-compatible object storage (AWS S3, MinIO, moto): upload a folder under a
key prefix, download a prefix into a local folder verifying every file, delete a prefix.

Keys are ``<key_prefix><map_id>/<generation>/<relative path>``; the generation is a fresh token
per publish, so a new upload never overwrites files a reader may be downloading. Credentials
come from boto3's usual chain (``AWS_ACCESS_KEY_ID``/``AWS_SECRET_ACCESS_KEY``, a profile, an
instance role). ``boto3`` is imported only when a ``BlobStore`` is built.
"""
from __future__ import annotations

import hashlib
import logging
import os
import secrets
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from .base import StoreError

logger = logging.getLogger(__name__)

_CHUNK = 1 << 20
_TRANSFER_THREADS = 8


class BlobIntegrityError(StoreError):
    """A downloaded file does not match the size or SHA-256 recorded at publish time."""


def file_digest(path: Path) -> tuple[int, str]:
    """-> (size in bytes, SHA-256 hex) of a local file."""
    h, size = hashlib.sha256(), 0
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
            size += len(chunk)
    return size, h.hexdigest()


def folder_manifest(folder: Path) -> dict[str, dict]:
    """{relative posix path: {"size", "sha256"}} of the regular files below ``folder``;
    raises StoreError on a symlink (a published map holds plain files only)."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            if os.path.islink(os.path.join(root, name)):
                raise StoreError(f"{os.path.join(root, name)}: symlinks cannot be published")
        for name in files:
            path = Path(root) / name
            size, sha = file_digest(path)
            out[path.relative_to(folder).as_posix()] = {"size": size, "sha256": sha}
    return out


class BlobStore:
    """One bucket (created when missing if ``create_bucket``), all keys below ``key_prefix``."""

    def __init__(self, bucket: str, endpoint_url: str | None = None, region: str | None = None,
                 key_prefix: str = "", create_bucket: bool = True, client=None):
        if not bucket:
            raise ValueError("s3_bucket: a bucket name is required for the cloud store")
        if key_prefix and not key_prefix.endswith("/"):
            key_prefix += "/"
        self.bucket, self.key_prefix, self.endpoint_url = bucket, key_prefix, endpoint_url
        if client is None:
            try:
                import boto3
                from botocore.config import Config
            except ImportError:  # pragma: no cover - depends on the install
                raise StoreError("the cloud store needs boto3: pip install 'cloudvision-vps[cloud]'") \
                    from None
            client = boto3.client(
                "s3", endpoint_url=endpoint_url, region_name=region or "us-east-1",
                config=Config(retries={"max_attempts": 5, "mode": "standard"},
                              max_pool_connections=2 * _TRANSFER_THREADS,
                              s3={"addressing_style": "path"}))
        self.client = client
        self._ensure_bucket(create_bucket)

    def __repr__(self) -> str:
        where = f" at {self.endpoint_url}" if self.endpoint_url else ""
        return f"BlobStore(s3://{self.bucket}/{self.key_prefix}{where})"

    def _ensure_bucket(self, create: bool) -> None:
        from botocore.exceptions import ClientError

        try:
            self.client.head_bucket(Bucket=self.bucket)
            return
        except ClientError as exc:
            code = str(exc.response.get("Error", {}).get("Code", ""))
            if code not in ("404", "NoSuchBucket", "NotFound") or not create:
                raise StoreError(f"s3://{self.bucket}: {exc}") from None
        logger.info("creating bucket %s", self.bucket)
        try:
            self.client.create_bucket(Bucket=self.bucket)
        except ClientError as exc:
            code = str(exc.response.get("Error", {}).get("Code", ""))
            if code not in ("BucketAlreadyOwnedByYou", "BucketAlreadyExists"):
                raise StoreError(f"s3://{self.bucket}: cannot create the bucket: {exc}") from None

    # ---------------------------------------------------------------- keys
    def map_prefix(self, map_id: str) -> str:
        return f"{self.key_prefix}{map_id}/"

    def new_generation_prefix(self, map_id: str) -> str:
        return f"{self.map_prefix(map_id)}{secrets.token_hex(8)}/"

    # ---------------------------------------------------------------- transfers
    def upload_folder(self, folder: Path, prefix: str, manifest: dict[str, dict]) -> None:
        """Upload every file of ``manifest`` (paths relative to ``folder``) under ``prefix``;
        the object's metadata carries its SHA-256."""
        def put(rel: str) -> None:
            with open(folder / rel, "rb") as f:
                self.client.put_object(Bucket=self.bucket, Key=prefix + rel, Body=f,
                                       Metadata={"sha256": manifest[rel]["sha256"]})

        self._parallel(put, sorted(manifest))

    def download_folder(self, prefix: str, manifest: dict[str, dict], dest: Path) -> None:
        """Download the files of ``manifest`` from ``prefix`` into ``dest`` (created), checking
        each file's size and SHA-256 against the manifest; raises BlobIntegrityError."""
        from botocore.exceptions import ClientError

        def get(rel: str) -> None:
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                body = self.client.get_object(Bucket=self.bucket, Key=prefix + rel)["Body"]
            except ClientError as exc:
                raise BlobIntegrityError(f"s3://{self.bucket}/{prefix}{rel}: {exc}") from None
            h, size = hashlib.sha256(), 0
            with open(target, "wb") as f:
                for chunk in body.iter_chunks(_CHUNK):
                    h.update(chunk)
                    size += len(chunk)
                    f.write(chunk)
            want = manifest[rel]
            if size != want["size"] or h.hexdigest() != want["sha256"]:
                raise BlobIntegrityError(
                    f"s3://{self.bucket}/{prefix}{rel}: got {size} bytes with sha256 "
                    f"{h.hexdigest()}, published {want['size']} bytes with {want['sha256']}")

        dest.mkdir(parents=True, exist_ok=True)
        self._parallel(get, sorted(manifest))

    def _parallel(self, fn, items: list[str]) -> None:
        if len(items) <= 1:
            for item in items:
                fn(item)
            return
        with ThreadPoolExecutor(max_workers=min(_TRANSFER_THREADS, len(items)),
                                thread_name_prefix="s3") as pool:
            for future in [pool.submit(fn, item) for item in items]:
                future.result()  # re-raises the first failure

    # ---------------------------------------------------------------- listing, deleting
    def list_keys(self, prefix: str) -> list[str]:
        keys = []
        for page in self.client.get_paginator("list_objects_v2").paginate(
                Bucket=self.bucket, Prefix=prefix):
            keys += [o["Key"] for o in page.get("Contents", [])]
        return keys

    def list_children(self, prefix: str) -> list[str]:
        """The 'folders' directly below ``prefix`` (names, no slashes)."""
        names = []
        for page in self.client.get_paginator("list_objects_v2").paginate(
                Bucket=self.bucket, Prefix=prefix, Delimiter="/"):
            names += [p["Prefix"][len(prefix):].rstrip("/") for p in page.get("CommonPrefixes", [])]
        return names

    def delete_prefix(self, prefix: str) -> int:
        """Delete every object below ``prefix``; -> number deleted."""
        if not prefix.endswith("/") or prefix == self.key_prefix:
            raise ValueError(f"refusing to delete below {prefix!r}: not one map's prefix")
        keys = self.list_keys(prefix)
        for i in range(0, len(keys), 1000):
            batch = [{"Key": k} for k in keys[i:i + 1000]]
            out = self.client.delete_objects(Bucket=self.bucket,
                                             Delete={"Objects": batch, "Quiet": True})
            if out.get("Errors"):
                raise StoreError(f"s3://{self.bucket}/{prefix}: could not delete "
                                 f"{len(out['Errors'])} object(s): {out['Errors'][0]}")
        return len(keys)
