"""Datagram fuzzing: whatever a datagram holds, the decoder either refuses it (``DatagramError``) or returns a
message that every later stage can take: the recording's CDR encoder, the datagram encoder, and a decode of that.

The datagrams are built in the valid format (header, frames, body) with random stamps, flags, counts, names and
doubles, so they reach the value checks instead of failing at the magic bytes.
"""

from __future__ import annotations

import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from omnifuse.estimator import Estimate
from omnifuse.io import cdr
from omnifuse.live import datagram as dg

CTX = dg.Context(joint_names=("track_1", "track_2", "track_3", "track_4"), imu_frame_id="imu_link")

any_double = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 1.0, -1.0, 1e300]),
                       st.floats(-10.0, 10.0))
stamps = st.one_of(st.integers(-(2**63), 2**63 - 1), st.integers(1, dg.MAX_STAMP_NS + 10**10),
                   st.sampled_from([0, 1, -1, 2**62, dg.MAX_STAMP_NS, dg.MAX_STAMP_NS + 1]))
raw_names = st.one_of(st.binary(max_size=70), st.text(max_size=20).map(lambda t: t.encode("utf-8", "surrogatepass")))


@st.composite
def valid_format(draw: st.DrawFn) -> bytes:
    msg_type = draw(st.sampled_from([1, 2, 3, 4]))
    flags = draw(st.one_of(st.integers(0, 63), st.integers(0, 0xFFFF)))
    body = b""
    if flags & dg.FLAG_FRAMES:
        count = draw(st.integers(0, 3))
        body += bytes([count]) + b"".join(bytes([min(len(n), 255)]) + n for n in draw(
            st.lists(raw_names, min_size=count, max_size=count)))
    if msg_type == 1:
        n = draw(st.one_of(st.just(4), st.integers(0, 40)))
        body += struct.pack("<B3x", n)
        if flags & dg.FLAG_JOINT_NAMES:
            body += b"".join(bytes([min(len(x), 255)]) + x for x in draw(st.lists(raw_names, min_size=n, max_size=n)))
        doubles = n * (bool(flags & dg.FLAG_POSITION) + bool(flags & dg.FLAG_VELOCITY))
    else:
        full = bool(flags & dg.FLAG_FULL_COVARIANCE)
        doubles = {2: 37 if full else 19, 3: 42 if full else 12, 4: 24}[msg_type]
    doubles += draw(st.sampled_from([0, 0, 0, -1, 1]))
    values = draw(st.lists(any_double, min_size=max(0, doubles), max_size=max(0, doubles)))
    body += struct.pack(f"<{len(values)}d", *values)
    header = struct.pack("<2sBBIqHH", b"OF", 1, msg_type, draw(st.integers(0, 2**32 - 1)), draw(stamps),
                         len(body) & 0xFFFF, flags)
    return header + body


@settings(max_examples=2000, deadline=None)
@given(valid_format())
def test_what_decodes_can_be_recorded_and_sent_again(data: bytes) -> None:
    try:
        gram = dg.decode(data, CTX)
    except dg.DatagramError as exc:
        assert exc.kind in dg.ERROR_KINDS
        return
    assert 0 < gram.stamp_ns <= dg.MAX_STAMP_NS
    msg = gram.message
    if isinstance(msg, Estimate):
        values = [msg.x, msg.y, msg.yaw, *msg.twist, *msg.pose_covariance.ravel(), *msg.twist_covariance.ravel()]
        assert all(math.isfinite(v) for v in values)
    else:
        assert isinstance(cdr.encode(msg), bytes)  # what the live recording writes
        for name in (getattr(msg, "frame_id", ""), *getattr(msg, "name", ())):
            assert name.isprintable()
    again = dg.decode(dg.encode(gram.role, msg, gram.seq, CTX), CTX)
    assert (again.role, again.stamp_ns) == (gram.role, gram.stamp_ns)
