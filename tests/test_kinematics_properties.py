"""Properties of the kinematic model over random non-singular vehicles (hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from omnifuse.errors import SingularLayoutError
from omnifuse.kinematics import forward, inverse, observability
from omnifuse.vehicle import Track, Vehicle

angles = st.floats(min_value=5.0, max_value=175.0).filter(lambda d: abs(d - 90.0) > 5.0)
offsets = st.floats(min_value=-0.5, max_value=0.5)
speeds = st.floats(min_value=-2.0, max_value=2.0)


@st.composite
def vehicles(draw, min_tracks: int = 3, max_tracks: int = 8) -> Vehicle:
    n = draw(st.integers(min_tracks, max_tracks))
    tracks = tuple(
        Track(f"t{i}", draw(offsets), draw(angles), draw(st.floats(1.0, 50.0)), draw(st.floats(0.01, 0.2)),
              draw(st.sampled_from([1, -1])))
        for i in range(n)
    )
    vehicle = Vehicle("random", tracks)
    try:
        observable = observability(vehicle)
    except SingularLayoutError:
        assume(False)
    a = np.array([[1.0, t.tan_delta, -t.lateral_offset_m] for t in tracks])
    assume(observable and np.linalg.cond(a) < 1e4)
    return vehicle


@settings(max_examples=150, deadline=None)
@given(vehicles(), speeds, speeds, st.floats(-3.0, 3.0))
def test_inverse_then_forward_is_the_identity(vehicle, v_x, v_y, omega):
    body = forward(vehicle, inverse(vehicle, v_x, v_y, omega))
    np.testing.assert_allclose(body.twist, [v_x, v_y, omega], atol=1e-8 * (1 + abs(v_x) + abs(v_y) + abs(omega)))


@settings(max_examples=150, deadline=None)
@given(vehicles(), speeds, speeds, st.floats(-3.0, 3.0))
def test_forward_is_exact_for_consistent_speeds(vehicle, v_x, v_y, omega):
    assert forward(vehicle, inverse(vehicle, v_x, v_y, omega)).residual < 1e-9


@settings(max_examples=100, deadline=None)
@given(vehicles(min_tracks=3, max_tracks=5), st.data())
def test_twist_covariance_shrinks_as_tracks_are_added(vehicle, data):
    extra = Track("extra", data.draw(offsets), data.draw(angles), 10.0, 0.05, 1)
    bigger = Vehicle("bigger", (*vehicle.tracks, extra))
    small = forward(vehicle, [0.0] * len(vehicle.tracks)).covariance
    large = forward(bigger, [0.0] * len(bigger.tracks)).covariance
    # Adding a constraint can only add information: small - large is positive semi-definite.
    assert np.min(np.linalg.eigvalsh(small - large)) > -1e-9 * np.max(np.abs(small))
    assert np.trace(large) <= np.trace(small) + 1e-12
