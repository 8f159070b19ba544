"""Sending measurements as omnifuse datagrams: ``omnifuse send`` and the estimate sink of ``omnifuse live``."""

from __future__ import annotations

import socket
import sys
import time
from collections.abc import Iterable
from typing import Any

from omnifuse.estimator import Estimate
from omnifuse.live import datagram as dg
from omnifuse.messages import Message

SENDABLE_ROLES = tuple(r for r in dg.TYPE_OF_ROLE if r != dg.ROLE_OF_TYPE[dg.TYPE_ESTIMATE])
DEFAULT_MAX_RATE_HZ = 4000.0  # as-fast-as-possible still paces, so a loopback receiver's buffer never overflows


class DatagramSender:
    """A UDP socket that numbers its datagrams (``seq`` counts up from 0, one sequence per sender)."""

    def __init__(self, host: str, port: int, ctx: dg.Context = dg.DEFAULT_CONTEXT) -> None:
        self.address = (host, port)
        self.ctx = ctx
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.seq = 0
        self.sent = 0
        self.send_errors = 0

    def send(self, role: str, msg: Message | Estimate) -> int:
        """Encode and send one message; returns the bytes sent (0 when the network refused it)."""
        data = dg.encode(role, msg, self.seq, self.ctx)  # type: ignore[arg-type]
        self.seq = (self.seq + 1) % dg.SEQ_MODULO
        try:
            self.sock.sendto(data, self.address)
        except OSError:
            self.send_errors += 1
            return 0
        self.sent += 1
        return len(data)

    def close(self) -> None:
        self.sock.close()


def stream(messages: Iterable[tuple[str, Message]], sender: DatagramSender, *, rate: float | None = 1.0,
           max_rate_hz: float = DEFAULT_MAX_RATE_HZ, progress: bool = False) -> dict[str, Any]:
    """Send a log's measurements in stamp order, paced at ``rate`` x real time (None: as fast as allowed).

    Real-time pacing follows the stamps; either way no more than ``max_rate_hz`` datagrams leave per second.
    Roles without a datagram type (ground truth, tf) are counted in ``skipped`` and not sent.
    """
    gap = 1.0 / max_rate_hz if max_rate_hz > 0 else 0.0
    sent: dict[str, int] = {}
    skipped: dict[str, int] = {}
    wall0 = time.perf_counter()
    next_t = wall0
    stamp0: int | None = None
    n_bytes = 0
    last_report = wall0
    for role, msg in messages:
        if role not in SENDABLE_ROLES:
            skipped[role] = skipped.get(role, 0) + 1
            continue
        target = next_t
        if rate is not None:
            stamp0 = msg.stamp_ns if stamp0 is None else stamp0
            target = max(target, wall0 + (msg.stamp_ns - stamp0) * 1e-9 / rate)
        now = time.perf_counter()
        if target - now > 0.0005:
            time.sleep(target - now)
        n_bytes += sender.send(role, msg)
        sent[role] = sent.get(role, 0) + 1
        next_t = max(target, now) + gap
        if progress and now - last_report > 2.0:
            last_report = now
            print(f"omnifuse send: {sum(sent.values())} datagrams", file=sys.stderr)
    wall = time.perf_counter() - wall0
    return {"sent": sent, "sent_total": sum(sent.values()), "skipped": skipped, "bytes": n_bytes,
            "send_errors": sender.send_errors, "wall_s": wall}


class UdpEstimateSink:
    """A runner sink that sends every estimate as a type-4 datagram (``--estimate-to``) for the controller."""

    def __init__(self, host: str, port: int) -> None:
        self.sender = DatagramSender(host, port)

    def on_input(self, role: str, msg: Message) -> None:
        pass

    def on_estimate(self, estimate: Estimate) -> None:
        self.sender.send(dg.ROLE_OF_TYPE[dg.TYPE_ESTIMATE], estimate)

    def close(self) -> None:
        self.sender.close()

    def counts(self) -> dict[str, Any]:
        return {"sent": self.sender.sent, "send_errors": self.sender.send_errors,
                "to": f"udp://{self.sender.address[0]}:{self.sender.address[1]}"}
