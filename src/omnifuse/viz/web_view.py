"""A screenshot of a recording in Rerun's web viewer, in headless Chromium (no GPU, no display needed).

The native viewer does not draw on a machine without a GPU; the web viewer does, with SwiftShader. The bundled
``rerun`` binary (``rerun_cli`` in the rerun-sdk wheel) serves the recording and the viewer on loopback, and a
Chromium driven over its DevTools pipe (``--remote-debugging-pipe``: no port, no extra package) loads the page and
takes screenshots until the picture holds still. Chromium's own ``--screenshot --virtual-time-budget`` is not
used: virtual time runs on while the viewer's WebAssembly compiles, so it captures the loading page.

Both processes are started in their own process group and ended, whatever happens, when the context closes.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import os
import select
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from omnifuse.errors import OmnifuseError
from omnifuse.viz.drawn import is_loading_screen

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
CHROMIUM_FLAGS = (
    "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-gpu-sandbox", "--disable-dev-shm-usage", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--hide-scrollbars", "--mute-audio", "--disable-breakpad",
    "--disable-crash-reporter",
)
START_TIMEOUT_S = 30.0


def find_chromium() -> str | None:
    """Path of a Chromium (or Chrome) on PATH, or None."""
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


def rerun_binary() -> Path:
    """The viewer binary bundled in the rerun-sdk wheel (the ``rerun`` script on PATH is a Python wrapper)."""
    try:
        import rerun_cli
    except ImportError:
        raise OmnifuseError("the Rerun view needs rerun-sdk (pip install 'omnifuse[viz]')") from None
    binary = Path(rerun_cli.__file__).parent / "rerun"
    if not binary.is_file():
        raise OmnifuseError(f"{binary}: the rerun-sdk wheel has no viewer binary")
    return binary


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _wait_for_port(port: int, proc: subprocess.Popen, what: str, timeout_s: float = START_TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        if proc.poll() is not None:
            raise OmnifuseError(f"{what} exited with status {proc.returncode} before listening on port {port}")
        if time.monotonic() > deadline:
            raise OmnifuseError(f"{what} did not listen on port {port} within {timeout_s:.0f} s")
        time.sleep(0.1)


def _end(proc: subprocess.Popen, first: int = signal.SIGINT, grace_s: float = 5.0) -> None:
    """Signal the process group of ``proc`` (started with start_new_session), then kill it if it lingers."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, first)
            proc.wait(grace_s)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
    with suppress(ProcessLookupError):  # the group's children (Chromium's renderer and GPU processes)
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(grace_s)


@contextmanager
def served_recording(rrd: str | Path, workdir: Path) -> Iterator[str]:
    """Serve ``rrd`` and the web viewer on loopback; yields the page URL that opens the recording."""
    rrd = Path(rrd)
    if not rrd.is_file():
        raise OmnifuseError(f"{rrd}: no such recording")
    grpc_port, web_port = _free_port(), _free_port()
    env = dict(os.environ, RERUN_ANALYTICS="0", CI=os.environ.get("CI", "1"),
               XDG_CONFIG_HOME=str(workdir / "rerun-config"))
    log = (workdir / "rerun-server.log").open("wb")
    proc = subprocess.Popen([str(rerun_binary()), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
                             "--web-viewer-port", str(web_port), str(rrd)],
                            env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=log, start_new_session=True)
    try:
        _wait_for_port(grpc_port, proc, "the Rerun server")
        _wait_for_port(web_port, proc, "the Rerun web viewer")
        proxy = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        yield f"http://127.0.0.1:{web_port}/?url={quote(proxy, safe='')}"
    finally:
        _end(proc)
        log.close()


class DevToolsPipe:
    """The Chrome DevTools Protocol over ``--remote-debugging-pipe`` (JSON messages ended by NUL on fds 3/4)."""

    def __init__(self, to_browser: int, from_browser: int) -> None:
        self._out = to_browser
        self._in = from_browser
        self._buffer = b""
        self._next_id = 0

    def call(self, method: str, params: dict[str, Any] | None = None, session: str | None = None,
             timeout_s: float = 60.0) -> dict[str, Any]:
        """Send one command and return its result (events that arrive meanwhile are dropped)."""
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self._out, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while True:
            while b"\0" not in self._buffer:
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([self._in], [], [], left)[0]:
                    raise OmnifuseError(f"Chromium did not answer {method} within {timeout_s:.0f} s")
                chunk = os.read(self._in, 1 << 20)
                if not chunk:
                    raise OmnifuseError(f"Chromium closed its DevTools pipe during {method}")
                self._buffer += chunk
            raw, self._buffer = self._buffer.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise OmnifuseError(f"Chromium: {method}: {reply['error'].get('message', reply['error'])}")
                return reply.get("result", {})


@contextmanager
def chromium_page(chromium: str, url: str, width: int, height: int,
                  workdir: Path) -> Iterator[tuple[DevToolsPipe, str]]:
    """A headless Chromium with a fresh profile and a page opened at ``url``, ``width`` x ``height`` CSS pixels at
    scale 1; yields the DevTools pipe and the page's session id."""
    profile = workdir / "chromium-profile"
    to_read, to_browser = os.pipe()  # Chromium reads commands on fd 3
    from_browser, to_write = os.pipe()  # and writes replies on fd 4

    def child_fds() -> None:
        os.dup2(to_read, 3)
        os.dup2(to_write, 4)

    log = (workdir / "chromium.log").open("wb")
    proc = subprocess.Popen([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                             f"--window-size={width},{height}", "--remote-debugging-pipe", "about:blank"],
                            pass_fds=(3, 4), preexec_fn=child_fds, stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                            start_new_session=True)
    os.close(to_read)
    os.close(to_write)
    try:
        pipe = DevToolsPipe(to_browser, from_browser)
        # a page created at the URL, rather than about:blank navigated there: a navigation to another site swaps
        # the renderer process, which can leave the session detached
        target = pipe.call("Target.createTarget", {"url": url},
                           timeout_s=START_TIMEOUT_S)["targetId"]
        session = pipe.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        pipe.call("Emulation.setDeviceMetricsOverride",
                  {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False}, session)
        yield pipe, session
        with suppress(OmnifuseError):
            pipe.call("Browser.close", timeout_s=5)
    finally:
        _end(proc, signal.SIGTERM)
        os.close(to_browser)
        os.close(from_browser)
        log.close()


@dataclass(frozen=True)
class Screenshot:
    """The last capture (PNG bytes and RGB pixels), whether it had stopped changing, and the seconds it took."""

    png: bytes
    rgb: np.ndarray
    settled: bool
    seconds: float
    captures: int


def _decode(png: bytes) -> np.ndarray:
    from PIL import Image

    with Image.open(io.BytesIO(png)) as image:
        return np.asarray(image.convert("RGB"))


def screenshot_recording(rrd: str | Path, *, width: int = 1600, height: int = 1000, timeout_s: float = 240.0,
                         settle_s: float = 4.0, chromium: str | None = None) -> Screenshot:
    """Open ``rrd`` in the web viewer and capture the page until it has stopped changing: past the loading page,
    the same picture for at least ``settle_s`` seconds and three captures. After ``timeout_s`` the last capture is
    returned with ``settled`` False."""
    browser = chromium or find_chromium()
    if browser is None:
        raise OmnifuseError("the Rerun view screenshot needs Chromium (e.g. apt-get install chromium)")
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="omnifuse-web-view-") as tmp:
        workdir = Path(tmp)
        with served_recording(rrd, workdir) as url, \
                chromium_page(browser, url, width, height, workdir) as (pipe, page):
            same_since: float | None = None
            last_digest = ""
            repeats = captures = 0
            while True:
                time.sleep(0.5)
                try:
                    png = base64.b64decode(pipe.call("Page.captureScreenshot", {"format": "png"}, page)["data"])
                except OmnifuseError as exc:
                    log = (workdir / "chromium.log").read_text(errors="replace").strip().splitlines()
                    raise OmnifuseError(f"{exc} (Chromium's last log line: {log[-1] if log else 'none'})") from None
                captures += 1
                rgb = _decode(png)
                now = time.monotonic()
                digest = hashlib.sha256(rgb.tobytes()).hexdigest()
                if digest != last_digest or is_loading_screen(rgb):
                    last_digest, same_since, repeats = digest, now, 0
                else:
                    repeats += 1
                settled = repeats >= 2 and same_since is not None and now - same_since >= settle_s
                if settled or now - start > timeout_s:
                    return Screenshot(png, rgb, settled, now - start, captures)
