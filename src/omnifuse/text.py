"""Strings from untrusted files and datagrams made safe to print on a terminal.

A channel, schema, metadata or attachment name in someone else's MCAP can hold terminal escape sequences (ESC
sets the window title, erases lines, fakes output) or newlines (fakes whole lines). :func:`printable` shows such
characters as Python-style escapes (``\\x1b``, ``\\n``, ``\\u202e``) and keeps every other character, so the
name stays recognisable and one name is always one line.
"""

from __future__ import annotations

import sys
import unicodedata

_SAFE_CATEGORIES_EXCLUDED = frozenset({"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"})
"""Control, format (bidi overrides), surrogate, private-use, unassigned, line and paragraph separators."""


def _escape(ch: str) -> str:
    code = ord(ch)
    if ch == "\n":
        return "\\n"
    if ch == "\r":
        return "\\r"
    if ch == "\t":
        return "\\t"
    if code < 0x100:
        return f"\\x{code:02x}"
    if code < 0x10000:
        return f"\\u{code:04x}"
    return f"\\U{code:08x}"


def is_printable(text: str) -> bool:
    """True when every character of ``text`` prints as itself (no control, format or separator characters)."""
    return all(ch == " " or unicodedata.category(ch) not in _SAFE_CATEGORIES_EXCLUDED for ch in text)


def printable(text: object) -> str:
    """``text`` (any value, ``str()``-ed; bytes decoded with replacement) with every unsafe character escaped, so
    the result is one line that cannot control a terminal."""
    if isinstance(text, bytes | bytearray | memoryview):
        text = bytes(text).decode("utf-8", "replace")
    text = str(text)
    if text.isascii() and text.isprintable():
        return text  # the common case, fast
    out = []
    for ch in text:
        if ch == " " or unicodedata.category(ch) not in _SAFE_CATEGORIES_EXCLUDED:
            out.append(ch)
        else:
            out.append(_escape(ch))
    return "".join(out)


def printable_lines(text: str) -> str:
    """:func:`printable` line by line: the text's own line breaks stay, nothing else can move the cursor."""
    return "\n".join(printable(line) for line in str(text).split("\n"))


WARNING_PREFIX = "omnifuse: warning: "


def warn(text: str) -> None:
    """One warning line on stderr, flushed (a live run's warning should show when it happens). ``text`` can name
    things from untrusted files: escaped, one line whatever it holds."""
    sys.stderr.write(WARNING_PREFIX + printable(text) + "\n")
    sys.stderr.flush()
