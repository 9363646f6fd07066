"""Worlds shipped with edgeloc: ``<name>.toml`` in this package (``default`` is the paper's).

A name without a path separator or ``.toml`` suffix is looked up here; anything else is
taken as a path to a world file (format: ``docs/world.md``).
"""

from __future__ import annotations

from pathlib import Path

_HERE = Path(__file__).resolve().parent


def names() -> list[str]:
    """Built-in world names, sorted."""
    return sorted(p.stem for p in _HERE.glob("*.toml"))


def path_of(name_or_path: str | Path) -> Path:
    """The file of a built-in world name, or ``name_or_path`` itself if it is a path."""
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or "/" in text or text.endswith(".toml"):
        return Path(name_or_path)
    return _HERE / f"{text}.toml"
