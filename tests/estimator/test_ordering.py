"""The reordering window, as a property: any arrival order within the window releases the sorted stream."""

from __future__ import annotations

import itertools
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omnifuse.estimator.ordering import MISMATCH_CONFIRM, TIME_RESET, ReorderQueue

ROLES = ("joint_states", "wheel_odom", "imu")
WINDOW = 50_000_000
JUMP = 1_000_000_000


@st.composite
def streams(draw: st.DrawFn) -> tuple[list[tuple[int, str]], list[tuple[int, str]]]:
    """(sorted unique stream, the same with delays below the window and some messages sent twice)."""
    n = draw(st.integers(1, 60))
    # gaps up to the jump threshold less the window (a delay within the window can stretch an observed gap by
    # up to the window): a larger gap in every stream at once is a time jump, tested below
    steps = draw(st.lists(st.integers(1, JUMP - WINDOW), min_size=n, max_size=n))
    stamps = list(itertools.accumulate(steps))
    items = [(s, draw(st.sampled_from(ROLES))) for s in stamps]
    delays = draw(st.lists(st.integers(0, WINDOW - 1), min_size=n, max_size=n))
    arrivals = sorted(range(n), key=lambda i: (items[i][0] + delays[i], i))
    sent = []
    for i in arrivals:
        sent.append(items[i])
        if draw(st.booleans()) and draw(st.booleans()):
            sent.append(items[i])
    return items, sent


@settings(max_examples=200, deadline=None)
@given(streams())
def test_any_order_within_the_window_releases_the_sorted_stream(data):
    items, sent = data
    queue = ReorderQueue(WINDOW, 1_000_000_000, ROLES)
    out = []
    for stamp, role in sent:
        out += queue.push(stamp, role, None)
    out += queue.drain()
    expected = sorted(items, key=lambda sr: (sr[0], ROLES.index(sr[1])))
    assert [(s, r) for s, r, _ in out] == expected
    assert queue.counts["duplicates"] == len(sent) - len(items)
    assert queue.counts["too_late"] == 0 and queue.counts["backward_jumps"] == 0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.one_of(st.integers(-10**12, 10**12), st.sampled_from([0, 1, 10**9, 2 * 10**9])),
                          st.sampled_from(ROLES)), max_size=80))
def test_arbitrary_stamps_never_raise_and_everything_is_accounted_for(sent):
    queue = ReorderQueue(WINDOW, 1_000_000_000, ROLES)
    out = []
    for stamp, role in sent:
        out += queue.push(stamp, role, None)
    out += queue.drain()
    released = [o for o in out if o[1] != TIME_RESET]
    c = queue.counts
    assert len(released) + c["duplicates"] + c["too_late"] + c["future_stamps"] + c["other_clock"] == len(sent)
    # between time resets, what is released is in stamp order, and nothing twice
    keys = []
    segment: list[int] = []
    for stamp, role, _ in out:
        if role == TIME_RESET:
            segment, keys = [], []
            continue
        assert not segment or stamp >= segment[-1]
        assert (stamp, role) not in keys
        segment.append(stamp)
        keys.append((stamp, role))


def _stream(seconds: float, start_ns: int = 10**18) -> list[tuple[int, str]]:
    """Joint states at 100 Hz and the IMU at 200 Hz, in stamp order."""
    out = [(start_ns + k * 5_000_000, "imu") for k in range(int(seconds * 200))]
    out += [(start_ns + k * 10_000_000 + 1, "joint_states") for k in range(int(seconds * 100))]
    return sorted(out)


def _run(sent: list[tuple[int, str]]) -> tuple[list[tuple[int, str]], ReorderQueue]:
    queue = ReorderQueue(WINDOW, JUMP, ROLES)
    out = []
    for stamp, role in sent:
        out += queue.push(stamp, role, None)
    out += queue.drain()
    return [(s, r) for s, r, _ in out], queue


def test_stamps_far_ahead_or_behind_are_dropped_and_never_move_the_clock():
    clean = _stream(5.0)
    bad = list(clean)
    year = 365 * 86400 * 10**9
    for i in (100, 101, 700, 1200):  # two in a row a year ahead, one 5 s ahead, one 5 s behind
        stamp, role = bad[i]
        bad[i] = (stamp + (year if i < 200 else 5 * 10**9 if i == 700 else -5 * 10**9), role)
    out, queue = _run(bad)
    assert out == [c for i, c in enumerate(clean) if i not in (100, 101, 700, 1200)]
    assert queue.counts["future_stamps"] == 3 and queue.counts["too_late"] == 1
    assert queue.counts["backward_jumps"] == 0 and queue.counts["clock_set_forward"] == 0
    assert queue.clock_mismatch == {} and queue.clock_error() is None


def test_a_first_message_stamped_far_off_does_not_set_the_clock():
    clean = _stream(1.0)
    out, queue = _run([(clean[0][0] + 10**15, "imu"), *clean])
    assert out == clean and queue.counts["future_stamps"] == 1


def test_every_stream_jumping_forward_together_is_a_clock_set_and_is_admitted():
    first, second = _stream(2.0), _stream(2.0, start_ns=10**18 + 3600 * 10**9)
    out, queue = _run([*first, *second])
    assert out == [*first, *second]
    assert queue.counts["clock_set_forward"] == 1 and queue.counts["future_stamps"] == 0


def test_every_stream_jumping_back_together_restarts_time():
    first, second = _stream(2.0), _stream(2.0, start_ns=10**18 - 3600 * 10**9)
    out, queue = _run([*first, *second])
    assert out == [*first, (second[0][0], TIME_RESET), *second]
    assert queue.counts["backward_jumps"] == 1 and queue.counts["too_late"] == 0


def test_one_stream_on_another_clock_is_found_and_dropped_with_one_clear_line():
    hours = 7 * 3600 * 10**9
    sent = [(s + (hours if r == "imu" else 0), r) for s, r in _stream(3.0)]
    out, queue = _run(sent)
    # the first stream to give a consistent clock keeps it (here the IMU, at twice the rate); the other is dropped
    assert [s for s, _ in out] == [s for s, r in sent if r == "imu"]
    assert set(queue.clock_mismatch) == {"joint_states"} and abs(queue.clock_mismatch["joint_states"] + 25200) < 1
    assert queue.counts["streams_on_other_clocks"] == 1 and queue.counts["backward_jumps"] == 0
    dropped = queue.counts["other_clock"] + queue.counts["too_late"]
    assert dropped == sum(1 for _, r in sent if r == "joint_states") and queue.counts["too_late"] <= MISMATCH_CONFIRM
    line = queue.clock_error()
    assert line is not None and "\n" not in line and "joint_states stamps are 25200 s behind imu" in line
    assert len(queue.warnings) == 1


class _GenericQueue(ReorderQueue):
    """The reference: every measurement through ``_place`` (the generic path), none through push's inline one."""

    push = ReorderQueue._push_generic


def _hostile(seed: int, window: int, rate: float = 1.0) -> list[tuple[int, str]]:
    """Joint states, IMU and odometry with equal stamps across streams, reordered within and beyond the window,
    duplicates (recent and long released), stamps far off, a stream on another clock for a while, and whole
    jumps of time forward and back; long enough that every lane evicts released stamps many times. ``rate``
    scales how often something goes wrong (a calm stream keeps long runs on the inline path)."""
    rng = random.Random(seed)
    roles = ROLES[:rng.randint(1, 3)]
    t = 10**18
    sent: list[tuple[int, str]] = []
    offset_role, offset_from, offset_to = rng.choice(roles), rng.randint(0, 1500), rng.randint(1500, 2500)
    for k in range(rng.randint(1500, 2500) * (1 if rate == 1.0 else 3)):
        t += rng.choice([5_000_000, 5_000_000, 2_500_000, 1, 0] if rate == 1.0 else [5_000_000, 1])
        role = rng.choice(roles)
        stamp = t
        r = rng.random() / rate
        if r < 0.05:
            stamp = t - rng.randint(0, window)  # reordered within the window
        elif r < 0.07:
            stamp = t - rng.randint(window + 1, window + 3 * JUMP // 2)  # too late, or a candidate behind
        elif r < 0.10 and sent:
            sent.append(rng.choice(sent[-700:]))  # a duplicate, maybe of a stamp long released
            continue
        elif r < 0.11:
            stamp = t + rng.choice([1, -1]) * rng.randint(2 * JUMP, 50 * JUMP)  # one stamp far off
        elif r < 0.113:
            t += rng.choice([1, -1]) * 3600 * 10**9  # time itself jumps (every stream from here)
            stamp = t
        if role == offset_role and offset_from <= k < offset_to and len(roles) > 1:
            stamp += 7 * 3600 * 10**9  # this stream on another clock for a while
        sent.append((stamp, role))
    return sent


def _state(queue: ReorderQueue) -> tuple:
    """Everything the queue decides by, its lanes as the reference keeps them (the inline path's pending
    evictions applied to copies)."""
    lanes = {}
    for role, lane in queue._lanes.items():
        released, known = list(lane.released), set(lane.known)
        while len(released) > 256:
            known.discard(released.pop(0))
        lanes[role] = (lane.rank, sorted(known), released)
    s = queue._streams
    return (queue.newest_ns, queue.released_ns, dict(queue.counts), list(queue.warnings), dict(s.mismatch_s),
            [h[:5] for h in queue._held], queue._seq, lanes, sorted(s.accepted_roles), s.accepted_total,
            {r: (start, list(offsets)) for r, (start, offsets) in s.runs.items()}, dict(s.seen_at), s.pushes,
            list(queue._pool.items), dict(s._reference), queue.clock_error())


@pytest.mark.parametrize(("window", "rate"), [(WINDOW, 1.0), (0, 1.0), (WINDOW, 0.03)])
@pytest.mark.parametrize("seed", range(10))
def test_the_inline_path_decides_what_the_generic_one_decides(seed, window, rate):
    """push (with its inline in-order path) against the generic path alone on a hostile stream: the same
    releases after every message, the same counts, warnings and state (checked every 97 messages and at the
    end), the same drain."""
    sent = _hostile(seed, window, rate)
    fast, generic = ReorderQueue(window, JUMP, ROLES), _GenericQueue(window, JUMP, ROLES)
    longest = 0  # the most released stamps a lane of the inline path held unsettled
    for i, (stamp, role) in enumerate(sent):
        msg = (i, role)
        assert fast.push(stamp, role, msg) == generic.push(stamp, role, msg), i
        longest = max(longest, *(len(lane.released) for lane in fast._lanes.values()), 0)
        if i % 97 == 0:
            assert _state(fast) == _state(generic), i
    assert _state(fast) == _state(generic)
    assert fast.drain() == generic.drain()
    assert _state(fast) == _state(generic)
    counts = fast.counts
    if rate == 1.0:  # the hostile cases happened
        assert counts["duplicates"] and counts["too_late"] and counts["future_stamps"]
    else:  # the inline path ran long enough to settle its lanes itself
        assert longest > 2 * 256


class _Admission:
    def __init__(self) -> None:
        self.expected, self.received = _Stamped, 0


class _Stamped:
    __slots__ = ("i", "stamp_ns")

    def __init__(self, stamp_ns: object, i: int) -> None:
        self.stamp_ns, self.i = stamp_ns, i

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Stamped) and (self.stamp_ns, self.i) == (other.stamp_ns, other.i)


@pytest.mark.parametrize(("window", "rate"), [(WINDOW, 1.0), (0, 1.0), (WINDOW, 0.03)])
@pytest.mark.parametrize("seed", range(6))
def test_push_run_decides_what_push_decides(seed, window, rate):
    """push_run (runs of in-order arrivals, the state in locals) against push one at a time on a hostile stream,
    with stamps that are not ints and messages of another type among them (admission's to refuse): what it
    takes is exactly what push would take inline, with the same releases, counts and state after every run."""
    rng = random.Random(seed)
    items: list[tuple[str, object]] = []
    for i, (stamp, role) in enumerate(_hostile(seed, window, rate)):
        items.append((role, _Stamped(stamp, i)))
        if rng.random() < 0.01:
            items.append((role, _Stamped(rng.choice([True, float(stamp), -1]), -i)))
        elif rng.random() < 0.01:
            items.append((role, ("not", "stamped", i)))
    fast, reference = ReorderQueue(window, JUMP, ROLES), ReorderQueue(window, JUMP, ROLES)
    admit = {role: _Admission() for role in ROLES}
    received = dict.fromkeys(ROLES, 0)
    taken = i = 0
    while i < len(items):
        stop = min(len(items), i + rng.randint(1, 300))
        released, j = fast.push_run(items, i, stop, admit)
        expected = []
        for role, msg in items[i:j]:
            expected += reference.push(msg.stamp_ns, role, msg)
            received[role] += 1
        assert released == expected, i
        assert {r: a.received for r, a in admit.items()} == received
        taken += j - i
        if j < stop:  # what the lane does not take goes the generic way (if admission lets it)
            role, msg = items[j]
            stamp = getattr(msg, "stamp_ns", None)
            if type(stamp) is int and stamp >= 0:
                assert fast.push(stamp, role, msg) == reference.push(stamp, role, msg)
            j += 1
        i = j
        assert _state(fast) == _state(reference), i
    assert fast.drain() == reference.drain()
    assert _state(fast) == _state(reference)
    assert taken > len(items) // 3
