"""Reasons the API shows to any key must not name the server's files: ``public_reason``
replaces known local paths by display names and any other absolute path by its last part."""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Mapping

# an absolute POSIX path: "/" then at least one segment, up to a quote, space, colon or comma
_ABS_PATH = re.compile(r"(?<![\w.:/])/(?:[^\s'\":,()\[\]]+/)*[^\s'\":,()\[\]/]+/?")


def public_reason(text: str, names: Mapping[str | os.PathLike, str] | None = None) -> str:
    """``text`` with each path of ``names`` (and anything below it) replaced by its display
    name, then every remaining absolute path by its file name.

    >>> public_reason("/srv/store/uploads/ab.part: not a readable ZIP archive",
    ...               {"/srv/store/uploads/ab.part": "upload"})
    'upload: not a readable ZIP archive'
    """
    out = str(text)
    # longest first, so a file's own name wins over the folder it lies in
    pairs = sorted(((str(Path(p)), n) for p, n in (names or {}).items() if str(p)),
                   key=lambda pn: -len(pn[0]))
    for path, name in pairs:
        out = re.sub(re.escape(path) + r"(/[^\s'\":,]*)?",
                     lambda m, n=name: n + (m.group(1) or ""), out)
    return _ABS_PATH.sub(lambda m: Path(m.group(0).rstrip("/")).name or "/", out)
