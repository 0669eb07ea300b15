"""API keys and roles. Roles nest: ``admin`` ⊃ ``scout`` ⊃ ``robot``.

Keys are kept only as SHA-256 digests and compared in constant time against every known
digest, so neither timing nor logs reveal them.
"""
from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass
from typing import Mapping

ROLE_LEVEL = {"robot": 1, "scout": 2, "admin": 3}


@dataclass(frozen=True)
class Principal:
    role: str
    key_id: str  # first 8 hex digits of the key's digest: safe to log

    def has(self, role: str) -> bool:
        return ROLE_LEVEL[self.role] >= ROLE_LEVEL[role]


def _digest(key: str) -> bytes:
    return hashlib.sha256(key.encode("utf-8")).digest()


class KeyRing:
    """Hashed API keys -> roles."""

    def __init__(self, keys: Mapping[str, str]):
        for role in keys.values():
            if role not in ROLE_LEVEL:
                raise ValueError(f"unknown role {role!r}; valid: {sorted(ROLE_LEVEL)}")
        self._entries = [(_digest(k), r) for k, r in keys.items()]

    def __len__(self) -> int:
        return len(self._entries)

    def authenticate(self, key: str | None) -> Principal | None:
        """-> the key's principal, or None for a missing or unknown key."""
        if not key:
            return None
        digest = _digest(key)
        found = None
        for known, role in self._entries:  # no early exit: same work for every key
            if hmac.compare_digest(known, digest):
                found = role
        return Principal(found, digest.hex()[:8]) if found else None
