"""Parsing untrusted JSON with bounds: size, nesting depth, strict numbers.

``json.loads`` alone accepts ``NaN``/``Infinity``, turns ``1e400`` into ``inf`` and raises
``RecursionError`` (not ``ValueError``) on deep nesting; ``loads_limited`` refuses all of
these with a ``ValueError`` naming the problem, before the parser recurses.
"""
from __future__ import annotations

import json
import math
import re

import numpy as np

# a JSON string, escapes included (linear: the two alternatives never overlap)
_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)
_OPEN = np.frombuffer(b"[{", np.uint8)
_CLOSE = np.frombuffer(b"]}", np.uint8)


def json_depth(data: bytes) -> int:
    """The deepest nesting of arrays/objects in JSON text (strings ignored); no parsing."""
    stripped = np.frombuffer(_STRING.sub(b'""', data), np.uint8)
    steps = np.isin(stripped, _OPEN).astype(np.int32) - np.isin(stripped, _CLOSE)
    return int(np.cumsum(steps).max(initial=0))


def _constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def _float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number {text[:40]} is out of range")
    return value


def loads_limited(data: bytes | str, max_bytes: int, max_depth: int, nonfinite: bool = False):
    """Parse JSON of at most ``max_bytes`` bytes and ``max_depth`` levels of nesting, numbers
    finite (no NaN, Infinity, 1e400) -> the document; raises ValueError. With ``nonfinite``
    those numbers parse as floats (nan, inf), for a schema that refuses them by name."""
    raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else bytes(data)
    if len(raw) > max_bytes:
        raise ValueError(f"{len(raw)} bytes is more than the {max_bytes} allowed")
    depth = json_depth(raw)
    if depth > max_depth:
        raise ValueError(f"nested {depth} levels deep, more than the {max_depth} allowed")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"not UTF-8 ({exc.reason} at byte {exc.start})") from None
    try:
        if nonfinite:
            return json.loads(text)
        return json.loads(text, parse_constant=_constant, parse_float=_float)
    except RecursionError:  # not reachable below max_depth, kept as a last line
        raise ValueError("nested too deeply") from None
