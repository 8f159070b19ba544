"""Sending measurements as omnifuse datagrams: ``omnifuse send`` and the estimate sink of ``omnifuse live``."""

from __future__ import annotations

import math
import socket
import sys
import time
from collections.abc import Iterable
from typing import Any

import numpy as np

from omnifuse.errors import OmnifuseError
from omnifuse.estimator import Estimate
from omnifuse.live import datagram as dg
from omnifuse.messages import Message

SENDABLE_ROLES = tuple(r for r in dg.TYPE_OF_ROLE if r != dg.ROLE_OF_TYPE[dg.TYPE_ESTIMATE])
DEFAULT_MAX_RATE_HZ = 4000.0  # as-fast-as-possible still paces, so a loopback receiver's buffer never overflows


def resolve_udp(host: str, port: int, what: str) -> tuple[int, tuple[Any, ...]]:
    """``(family, sockaddr)`` for a UDP destination, resolved once: a name that does not resolve is one error
    line, and no datagram waits for a DNS lookup later."""
    if not 0 < port < 65536:
        raise OmnifuseError(f"{what}: port {port} is not a port a datagram can be sent to (1..65535)")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError, OSError) as exc:
        raise OmnifuseError(f"{what}: cannot resolve {host!r}: {getattr(exc, 'strerror', None) or exc}") from None
    family, _, _, _, sockaddr = infos[0]
    return family, sockaddr


class DatagramSender:
    """A UDP socket that numbers its datagrams (``seq`` counts up from 0, one sequence per sender).

    The destination is resolved once, here. Send failures are counted by their reason (``errors``); the last
    one is kept in ``last_error`` for the report."""

    def __init__(self, host: str, port: int, ctx: dg.Context = dg.DEFAULT_CONTEXT, *, what: str = "--to") -> None:
        family, self.sockaddr = resolve_udp(host, port, what)
        self.address = (host, port)
        self.ctx = ctx
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.seq = 0
        self.sent = 0
        self.send_errors = 0
        self.errors: dict[str, int] = {}
        self.last_error = ""

    def _fail(self, reason: str, text: str) -> int:
        self.send_errors += 1
        self.errors[reason] = self.errors.get(reason, 0) + 1
        self.last_error = text
        return 0

    def send(self, role: str, msg: Message | Estimate) -> int:
        """Encode and send one message; returns the bytes sent (0 when it could not be encoded or sent)."""
        try:
            data = dg.encode(role, msg, self.seq, self.ctx)  # type: ignore[arg-type]
        except dg.DatagramError as exc:
            return self._fail(f"not_encodable_{exc.kind}", str(exc))
        self.seq = (self.seq + 1) % dg.SEQ_MODULO
        try:
            self.sock.sendto(data, self.sockaddr)
        except OSError as exc:
            return self._fail(exc.__class__.__name__, exc.strerror or str(exc))
        self.sent += 1
        return len(data)

    def close(self) -> None:
        self.sock.close()


def stream(messages: Iterable[tuple[str, Message]], sender: DatagramSender, *, rate: float | None = 1.0,
           max_rate_hz: float = DEFAULT_MAX_RATE_HZ, progress: bool = False) -> dict[str, Any]:
    """Send a log's measurements in stamp order, paced at ``rate`` x real time (None: as fast as allowed).

    Real-time pacing follows the stamps; either way no more than ``max_rate_hz`` datagrams leave per second.
    Roles without a datagram type (ground truth, tf) are counted in ``skipped`` and not sent; ``sent`` counts
    the datagrams the network took, ``failed`` (by reason) those it refused or that could not be encoded.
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
            time.sleep(min(target - now, 3600.0))  # a stamp far ahead in a log must not overflow sleep()
        size = sender.send(role, msg)
        if size:
            n_bytes += size
            sent[role] = sent.get(role, 0) + 1
        next_t = max(target, now) + gap
        if progress and now - last_report > 2.0:
            last_report = now
            print(f"omnifuse send: {sum(sent.values())} datagrams", file=sys.stderr)
    wall = time.perf_counter() - wall0
    return {"sent": sent, "sent_total": sum(sent.values()), "skipped": skipped, "bytes": n_bytes,
            "send_errors": sender.send_errors, "failed": dict(sender.errors), "last_error": sender.last_error,
            "wall_s": wall}


def estimate_problem(estimate: Estimate) -> str | None:
    """Why an estimate must not go to a controller (None: it may): not finite, or a pose covariance that is not
    positive definite."""
    pose = np.asarray(estimate.pose_covariance, float)
    values = [estimate.x, estimate.y, estimate.yaw]
    if not all(math.isfinite(v) for v in values) or not np.all(np.isfinite(estimate.twist)):
        return "not_finite"
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(estimate.twist_covariance))):
        return "not_finite"
    try:
        np.linalg.cholesky(0.5 * (pose + pose.T))
    except np.linalg.LinAlgError:
        return "covariance_not_positive_definite"
    return None


class UdpEstimateSink:
    """A runner sink that sends every estimate as a type-4 datagram (``--estimate-to``) for the controller.

    Only estimates that omnifuse's own decoder accepts leave (finite, a positive definite pose covariance,
    values within the datagram's ranges); the others are counted in ``withheld`` by reason."""

    def __init__(self, host: str, port: int) -> None:
        self.sender = DatagramSender(host, port, what=f"--estimate-to udp://{host}:{port}")
        self.withheld: dict[str, int] = {}

    def on_input(self, role: str, msg: Message) -> None:
        pass

    def on_estimate(self, estimate: Estimate) -> None:
        reason = estimate_problem(estimate)
        if reason is None:
            try:
                data = dg.encode_estimate(estimate, self.sender.seq)
                dg.decode(data)
            except dg.DatagramError as exc:
                reason = exc.kind
        if reason is not None:
            self.withheld[reason] = self.withheld.get(reason, 0) + 1
            return
        self.sender.send(dg.ROLE_OF_TYPE[dg.TYPE_ESTIMATE], estimate)

    def close(self) -> None:
        self.sender.close()

    def counts(self) -> dict[str, Any]:
        return {"sent": self.sender.sent, "send_errors": self.sender.send_errors, "failed": dict(self.sender.errors),
                "withheld": dict(self.withheld), "withheld_total": sum(self.withheld.values()),
                "to": f"udp://{self.sender.address[0]}:{self.sender.address[1]}"}
