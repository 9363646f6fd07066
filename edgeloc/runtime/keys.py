"""Site keys for signed landmarks, read from a file that only the service can read."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from edgeloc.errors import ConfigError

MIN_KEY_BYTES = 16


def read_site_key(path: str | os.PathLike[str]) -> bytes:
    """The key bytes (surrounding whitespace stripped). Refuses short keys and files that
    others can read, so a site key does not leak through a careless ``chmod``."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        data = p.read_bytes().strip()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the site key ({exc.strerror})") from exc
    if mode & (stat.S_IRWXG | stat.S_IRWXO) & ~stat.S_IRGRP:
        raise ConfigError(f"{p}: site key must not be accessible to others (chmod 600 or 640)")
    if len(data) < MIN_KEY_BYTES:
        raise ConfigError(f"{p}: site key is {len(data)} bytes; use at least {MIN_KEY_BYTES}")
    return data
