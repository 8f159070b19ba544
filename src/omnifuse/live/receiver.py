"""The UDP receiver: a thread that reads datagrams, decodes them and pushes the messages into a LiveSource.

Invalid datagrams (:class:`~omnifuse.live.datagram.DatagramError`) are counted by kind and dropped; so are
estimate datagrams (type 4), which flow the other way. Sequence numbers are tracked per sender address:
``seq_gaps`` counts datagrams that never arrived, ``seq_out_of_order`` those that came late.

Binding to anything but a loopback address needs ``allow_remote=True`` (``--bind-any`` on the command line):
a measurement socket open to a network is a decision, not a default. ``allow`` (``--allow 10.0.0.5,10.0.0.0/24``)
restricts who may send: datagrams from any other address are dropped and counted (``refused``).
"""

from __future__ import annotations

import ipaddress
import socket
import threading
import time
from typing import Any
from urllib.parse import urlparse

from omnifuse.errors import OmnifuseError
from omnifuse.live import datagram as dg
from omnifuse.live.source import LiveSource
from omnifuse.messages import ROLE_ESTIMATE

RECV_BUFFER_BYTES = 4 << 20  # ask the kernel for 4 MB (it caps at net.core.rmem_max)
MAX_PEERS = 1024  # per-sender state kept (sequence numbers, allow-list verdicts); beyond, it starts afresh

Network = ipaddress.IPv4Network | ipaddress.IPv6Network


def parse_allow(text: str) -> tuple[Network, ...]:
    """``ADDR[,CIDR...]`` (``10.0.0.5,10.0.0.0/24,fd00::/8``) -> networks; anything else is one error line."""
    nets: list[Network] = []
    for part in text.split(","):
        part = part.strip()
        try:
            nets.append(ipaddress.ip_network(part, strict=False))
        except ValueError:
            raise OmnifuseError(f"--allow: {part!r} is not an IP address or network (e.g. 10.0.0.5 or "
                                "10.0.0.0/24)") from None
    return tuple(nets)


def _peer_ip(peer: Any) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        ip = ipaddress.ip_address(str(peer[0]).split("%")[0])
    except (ValueError, IndexError, TypeError):
        return None
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        return ip.ipv4_mapped
    return ip


def parse_udp_url(url: str, what: str = "address") -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); anything else is a one-line error naming the option."""
    parsed = urlparse(url)
    try:
        port = parsed.port
    except ValueError:
        port = None
    if parsed.scheme != "udp" or not parsed.hostname or port is None or parsed.path not in ("", "/"):
        raise OmnifuseError(f"{what}: {url!r} is not udp://HOST:PORT")
    return parsed.hostname, port


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class UdpReceiver:
    """Receives omnifuse datagrams on ``(host, port)`` and pushes decoded messages into ``source``."""

    def __init__(self, host: str, port: int, source: LiveSource, ctx: dg.Context, *,
                 allow_remote: bool = False, allow: tuple[Network, ...] | None = None) -> None:
        if not is_loopback(host) and not allow_remote:
            raise OmnifuseError(f"--listen {host}:{port}: not a loopback address; binding to a network interface "
                                "needs --bind-any")
        self.source = source
        self.ctx = ctx
        self.allow = allow
        self.refused = 0
        self._verdicts: dict[Any, bool] = {}
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise OmnifuseError(f"--listen udp://{host}:{port}: cannot bind: {exc.strerror or exc}") from None
        self.sock.settimeout(0.1)
        self.address = self.sock.getsockname()[:2]
        self.datagrams = 0
        self.bytes = 0
        self.decoded: dict[str, int] = {}
        self.errors: dict[str, int] = {}
        self.ignored_estimates = 0
        self.seq_gaps = 0
        self.seq_out_of_order = 0
        self.last_error = ""
        self._last_seq: dict[Any, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="omnifuse-udp-receiver", daemon=True)

    def start(self) -> UdpReceiver:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.sock.close()

    def _run(self) -> None:
        recv = self.sock.recvfrom
        while not self._stop.is_set():
            try:
                data, peer = recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            arrival = time.perf_counter()
            self.handle(data, peer, arrival)

    def handle(self, data: bytes, peer: Any, arrival: float) -> None:
        """Decode one datagram and push its message (or count why not)."""
        self.datagrams += 1
        self.bytes += len(data)
        if self.allow is not None and not self._allowed(peer):
            self.refused += 1
            return
        try:
            gram = dg.decode(data, self.ctx)
        except dg.DatagramError as exc:
            self.errors[exc.kind] = self.errors.get(exc.kind, 0) + 1
            self.last_error = str(exc)
            return
        self._track_seq(peer, gram.seq)
        if gram.role == ROLE_ESTIMATE:
            self.ignored_estimates += 1
            return
        self.decoded[gram.role] = self.decoded.get(gram.role, 0) + 1
        self.source.push(gram.role, gram.message, arrival)  # type: ignore[arg-type]

    def _allowed(self, peer: Any) -> bool:
        verdict = self._verdicts.get(peer)
        if verdict is None:
            ip = _peer_ip(peer)
            verdict = ip is not None and any(ip in net for net in self.allow or ())
            if len(self._verdicts) >= MAX_PEERS:
                self._verdicts.clear()
            self._verdicts[peer] = verdict
        return verdict

    def _track_seq(self, peer: Any, seq: int) -> None:
        if peer not in self._last_seq and len(self._last_seq) >= MAX_PEERS:
            self._last_seq.clear()
        last = self._last_seq.get(peer)
        if last is not None:
            ahead = (seq - last) % dg.SEQ_MODULO
            if ahead == 0 or ahead > dg.SEQ_MODULO // 2:  # a repeat or an older datagram
                self.seq_out_of_order += 1
                return
            self.seq_gaps += ahead - 1
        self._last_seq[peer] = seq

    def counts(self) -> dict[str, Any]:
        return {"datagrams": self.datagrams, "bytes": self.bytes, "decoded": dict(self.decoded),
                "invalid": dict(self.errors), "invalid_total": sum(self.errors.values()),
                "ignored_estimates": self.ignored_estimates, "refused": self.refused,
                "allow": None if self.allow is None else [str(n) for n in self.allow], "seq_gaps": self.seq_gaps,
                "seq_out_of_order": self.seq_out_of_order, "last_error": self.last_error,
                "listen": f"udp://{self.address[0]}:{self.address[1]}"}
