"""The reordering window, as a property: any arrival order within the window releases the sorted stream."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from omnifuse.estimator.ordering import TIME_RESET, ReorderQueue

ROLES = ("joint_states", "wheel_odom", "imu")
WINDOW = 50_000_000


@st.composite
def streams(draw: st.DrawFn) -> tuple[list[tuple[int, str]], list[tuple[int, str]]]:
    """(sorted unique stream, the same with delays below the window and some messages sent twice)."""
    n = draw(st.integers(1, 60))
    stamps = sorted(draw(st.lists(st.integers(0, 2_000_000_000), min_size=n, max_size=n, unique=True)))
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
    assert len(released) + c["duplicates"] + c["too_late"] == len(sent)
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
