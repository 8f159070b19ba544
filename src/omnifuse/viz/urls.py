"""Checking a Rerun viewer URL before anything is opened (no Rerun import: the check runs on the core install)."""

from __future__ import annotations

import socket
from urllib.parse import urlparse

from omnifuse.errors import OmnifuseError


def check_connect_url(url: str) -> str:
    """``rerun+http://HOST:PORT/proxy`` (or ``rerun://``, ``rerun+https://``); anything else is a one-line error."""
    parsed = urlparse(url)
    try:
        port = parsed.port
    except ValueError:
        port = None
    if parsed.scheme not in ("rerun", "rerun+http", "rerun+https") or not parsed.hostname or port is None \
            or parsed.path != "/proxy":
        raise OmnifuseError(f"--connect {url!r}: expected rerun+http://HOST:PORT/proxy")
    return url


def viewer_reachable(url: str, timeout_s: float = 1.0) -> bool:
    """Whether something accepts TCP connections at the URL's host and port (a viewer's gRPC server)."""
    parsed = urlparse(url)
    try:
        with socket.create_connection((parsed.hostname or "", parsed.port or 0), timeout=timeout_s):
            return True
    except OSError:
        return False


def require_viewer(url: str) -> str:
    """``check_connect_url`` plus a one-line error when no viewer listens there (for replay and view)."""
    check_connect_url(url)
    if not viewer_reachable(url):
        parsed = urlparse(url)
        raise OmnifuseError(f"--connect {url}: no Rerun viewer listening on {parsed.hostname}:{parsed.port} "
                            f"(start one with: rerun --port {parsed.port})")
    return url
