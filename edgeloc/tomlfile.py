"""Reading a TOML file with every failure turned into a :class:`ConfigError` naming it.

Shared by the configuration loader and the simulator's world files (both layers may
import it: it depends on nothing but the error tree).
"""

from __future__ import annotations

import os
import tomllib
from typing import Any

from edgeloc.errors import ConfigError


def read_toml_file(path: str | os.PathLike[str], what: str = "config") -> dict[str, Any]:
    """The parsed document; ``what`` names the kind of file in the messages."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: no such {what} file") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not UTF-8 text (byte {exc.start}); is it a {what} file?"
        ) from exc
    except RecursionError as exc:
        raise ConfigError(f"{path}: not valid TOML: nested too deeply") from exc
