"""Reading the project's TOML files (vehicles, configs, scenarios, sweeps) with one kind of error message.

The readers share one schema checker (:class:`Field`, :func:`check_table`, :func:`check_unknown`): every
bad value is one line naming the file, the table where it helps, and the key.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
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
    except IsADirectoryError:
        raise OmnifuseError(f"{path}: a directory, not a {what}") from None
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


# ------------------------------------------------------------------------------------------------ schema
# One checker for every table of every TOML file: unknown keys, types, finite numbers, bounds and enumerations.
# Every error is one line that names the place (``where``: the file and, where it helps, the table) and the key.

VEC = "vec"   # a kind ``(VEC, n)``: a list of n finite numbers, returned as a tuple of floats


@dataclass(frozen=True, slots=True)
class Field:
    """How one key is checked.

    ``kind`` is ``bool``, ``str``, ``int``, ``float`` or ``(VEC, n)``. Numbers are checked against ``minimum`` /
    ``maximum`` (inclusive) and ``positive`` (> 0); strings against ``choices`` and ``nonempty``.
    """

    kind: Any
    minimum: float | None = None
    maximum: float | None = None
    positive: bool = False
    choices: tuple[str, ...] = ()
    nonempty: bool = False


def kind_of(default: Any) -> Any:
    """The kind a key has when its default is ``default`` (bool before int: a bool is an int in Python)."""
    for kind in (bool, int, float, str):
        if isinstance(default, kind):
            return kind
    if isinstance(default, tuple):
        return (VEC, len(default))
    raise TypeError(type(default))


def check_unknown(raw: dict[str, Any], allowed: Iterable[str], where: str, *, noun: str = "key(s)",
                  show_allowed: bool = False, label: Callable[[str], str] = str, suffix: str = "") -> None:
    """Reject keys of ``raw`` not in ``allowed``: ``where: unknown key(s) a, b[suffix][ (allowed: ...)]``."""
    allowed = set(allowed)
    unknown = sorted(set(raw) - allowed)
    if unknown:
        hint = f" (allowed: {', '.join(sorted(allowed))})" if show_allowed else ""
        raise OmnifuseError(f"{where}: unknown {noun} {', '.join(label(k) for k in unknown)}{suffix}{hint}")


def check_number(value: Any, where: str, key: str, *, whole: bool = False, split_words: bool = False) -> float | int:
    """A finite number (``whole``: an integer, a float like 2.0 included); else one error line.

    ``split_words`` says "must be a number" / "must be finite" apart (the vehicle schema's wording) instead of
    "must be a finite number".
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        got = f"{type(value).__name__} {value!r}" if split_words else f"{value!r}"
        words = "a number" if split_words else ("a whole number" if whole else "a finite number")
        raise OmnifuseError(f"{where}: key '{key}' must be {words}, got {got}")
    if whole:
        if isinstance(value, float) and not value.is_integer():
            raise OmnifuseError(f"{where}: key '{key}' must be a whole number, got {value!r}")
        return int(value)
    if not math.isfinite(value):
        words = "finite" if split_words else "a finite number"
        raise OmnifuseError(f"{where}: key '{key}' must be {words}, got {value!r}")
    return float(value)


def check_bounds(value: float, spec: Field, where: str, key: str) -> None:
    """``value`` against the spec's ``positive``, ``minimum`` and ``maximum``."""
    if spec.positive and value <= 0:
        raise OmnifuseError(f"{where}: key '{key}' must be positive, got {value}")
    lo, hi = spec.minimum, spec.maximum
    if lo is not None and hi is not None and not lo <= value <= hi:
        if lo == 0 and value < 0:
            raise OmnifuseError(f"{where}: key '{key}' must not be negative, got {value}")
        raise OmnifuseError(f"{where}: key '{key}' must be between {lo:g} and {hi:g}, got {value:g}")
    if lo is not None and value < lo:
        if lo == 0:
            raise OmnifuseError(f"{where}: key '{key}' must not be negative, got {value}")
        raise OmnifuseError(f"{where}: key '{key}' must be at least {lo:g}, got {value:g}")
    if hi is not None and value > hi:
        raise OmnifuseError(f"{where}: key '{key}' must be at most {hi:g}, got {value:g}")


def check_value(value: Any, spec: Field, where: str, key: str, *, split_words: bool = False) -> Any:
    """One value checked against its :class:`Field`; returns it converted (int, float, tuple of floats)."""
    kind = spec.kind
    if kind is bool:
        if not isinstance(value, bool):
            raise OmnifuseError(f"{where}: key '{key}' must be true or false, got {value!r}")
        return value
    if kind is str:
        if not isinstance(value, str) or (spec.nonempty and not value):
            words = "a non-empty string" if spec.nonempty else "a string"
            raise OmnifuseError(f"{where}: key '{key}' must be {words}, got {value!r}")
        if spec.choices and value not in spec.choices:
            raise OmnifuseError(f"{where}: key '{key}' must be one of {', '.join(spec.choices)}, got {value!r}")
        return value
    if isinstance(kind, tuple):
        n = kind[1]
        if not isinstance(value, list) or len(value) != n:
            raise OmnifuseError(f"{where}: key '{key}' must be a list of {n} numbers, got {value!r}")
        numbers = tuple(float(check_number(v, where, key, split_words=split_words)) for v in value)
        for v in numbers:
            check_bounds(v, spec, where, key)
        return numbers
    number = check_number(value, where, key, whole=kind is int, split_words=split_words)
    check_bounds(number, spec, where, key)
    return number


def check_table(raw: dict[str, Any], specs: dict[str, Field], where: str, *,
                label: Callable[[str], str] = str, split_words: bool = False) -> dict[str, Any]:
    """The keys of ``raw`` present in ``specs``, each checked (unknown keys are the caller's to reject first).

    ``label`` turns a key into the name errors use (e.g. ``"control.ramp_s"`` for a dotted table).
    """
    return {key: check_value(value, specs[key], where, label(key), split_words=split_words)
            for key, value in raw.items() if key in specs}


def dataclass_fields(cls: type, bounds: dict[str, Field] | None = None, *, minimum: float | None = None,
                     maximum: float | None = None) -> dict[str, Field]:
    """Specs for a settings dataclass: each field's kind from its default, bounds from ``bounds`` (whole specs)
    or else ``minimum``/``maximum`` for every number."""
    default = cls()
    specs: dict[str, Field] = {}
    for f in fields(cls):
        if bounds and f.name in bounds:
            specs[f.name] = bounds[f.name]
            continue
        try:
            kind = kind_of(getattr(default, f.name))
        except TypeError:
            continue            # a nested value (e.g. a tuple of tables): its reader checks it
        numeric = kind in (int, float) or isinstance(kind, tuple)
        specs[f.name] = Field(kind, minimum=minimum if numeric else None, maximum=maximum if numeric else None)
    return specs
