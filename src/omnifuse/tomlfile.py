"""Reading the project's TOML files (vehicles, configs, scenarios, sweeps) with one kind of error message."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from omnifuse.errors import OmnifuseError


def read_text_file(path: str | Path, what: str) -> str:
    """The text of ``path``; a missing or unreadable file is an OmnifuseError naming it and ``what`` it is."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise OmnifuseError(f"{path}: no such {what}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise OmnifuseError(f"{path}: cannot read {what}: {exc}") from None


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """Parse TOML text; a syntax error is an OmnifuseError naming ``source``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise OmnifuseError(f"{source}: not valid TOML: {exc}") from None


def read_toml_file(path: str | Path, what: str) -> dict[str, Any]:
    """Read and parse a TOML file (errors as :func:`read_text_file` and :func:`parse_toml`)."""
    return parse_toml(read_text_file(path, what), str(path))
