"""Omni-track kinematics: encoder conversion (Eqs. 1-2), forward and inverse, rotation, singular layouts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnifuse.errors import SingularLayoutError
from omnifuse.kinematics import (
    constraint_matrix,
    forward,
    inverse,
    motor_rate_to_track_speed,
    motor_rates_to_track_speeds,
    track_speed_to_motor_rate,
    track_speeds_to_motor_rates,
)
from omnifuse.vehicle import Track, Vehicle, load_vehicle

from support import VEHICLES


def make_vehicle(deltas, offsets, directions=None) -> Vehicle:
    directions = directions or [1] * len(deltas)
    layout = zip(deltas, offsets, directions, strict=True)
    tracks = tuple(Track(f"t{i + 1}", y, d, 12.0, 0.05, s) for i, (d, y, s) in enumerate(layout))
    return Vehicle("test", tracks, source="test.toml")


def test_encoder_conversion_follows_eq2_with_direction_sign():
    track = Track("t", 0.0, 45.0, gear_ratio=15.0, drive_wheel_radius_m=0.045, direction=-1)
    # s = direction * omega_M / i_MB * r_KN
    assert motor_rate_to_track_speed(100.0, track) == pytest.approx(-100.0 / 15.0 * 0.045)
    assert track_speed_to_motor_rate(motor_rate_to_track_speed(37.5, track), track) == pytest.approx(37.5)


def test_vector_conversions_are_inverse():
    vehicle = load_vehicle(VEHICLES / "paper-omnitrack.toml")
    speeds = np.array([0.1, -0.2, 0.3, 0.05])
    np.testing.assert_allclose(motor_rates_to_track_speeds(track_speeds_to_motor_rates(speeds, vehicle), vehicle),
                               speeds)


def test_issue_example_table2_row1_in_rep103():
    vehicle = load_vehicle(VEHICLES / "paper-omnitrack.toml")
    body = forward(vehicle, [0.1, -0.1, 0.1, -0.1])
    assert body.twist == pytest.approx([0.0, 0.1, 0.0], abs=1e-12)
    assert body.residual == pytest.approx(0.0, abs=1e-12)
    assert body.omega_observed


def test_rotation_in_place_is_recovered():
    vehicle = load_vehicle(VEHICLES / "paper-omnitrack.toml")
    speeds = inverse(vehicle, 0.0, 0.0, 0.5)
    # Left tracks run backwards, right tracks forwards: s_n = -omega * y_n.
    np.testing.assert_allclose(speeds, [-0.5 * t.lateral_offset_m for t in vehicle.tracks])
    assert forward(vehicle, speeds).twist == pytest.approx([0.0, 0.0, 0.5], abs=1e-12)


def test_inconsistent_tracks_show_up_in_the_residual():
    vehicle = load_vehicle(VEHICLES / "paper-omnitrack.toml")
    speeds = inverse(vehicle, 0.2, 0.1, 0.0)
    speeds[2] += 0.05  # track 3 slips
    body = forward(vehicle, speeds)
    # Four constraints, three unknowns: one redundant direction, (+1, -1, -1, +1)/2, carries the slip.
    assert body.residual == pytest.approx(0.025, rel=1e-9)
    np.testing.assert_allclose(body.track_residuals, [-0.0125, 0.0125, 0.0125, -0.0125], atol=1e-12)


def test_two_tracks_solve_translation_and_say_omega_is_unobserved():
    vehicle = make_vehicle([45.0, 135.0], [0.1, -0.1])
    body = forward(vehicle, [0.1, 0.0])
    assert body.twist == pytest.approx([0.05, 0.05, 0.0])
    assert not body.omega_observed
    assert body.covariance[2, 2] == 0.0


def test_weights_favour_the_quieter_tracks():
    vehicle = make_vehicle([45.0, 135.0, 45.0, 135.0], [0.225, 0.075, -0.075, -0.225])
    speeds = inverse(vehicle, 0.1, 0.0, 0.0)
    speeds[0] += 0.02
    equal = forward(vehicle, speeds, 0.01)
    distrust_first = forward(vehicle, speeds, [1.0, 0.01, 0.01, 0.01])
    assert abs(distrust_first.v_x - 0.1) < abs(equal.v_x - 0.1)


@pytest.mark.parametrize(
    ("deltas", "offsets", "needle"),
    [
        ([45.0, 45.0, 225.0], [0.2, 0.0, -0.2], "same tan(roller_delta)"),
        ([90.0, 45.0], [0.1, -0.1], "at 90 deg"),
        ([0.0, 180.0, 0.0, 180.0], [0.3, 0.1, -0.1, -0.3], "same tan(roller_delta)"),
    ],
)
def test_singular_layouts_raise_naming_the_tracks(deltas, offsets, needle):
    vehicle = make_vehicle(deltas, offsets)
    with pytest.raises(SingularLayoutError) as info:
        forward(vehicle, [0.1] * len(deltas))
    assert needle in str(info.value)
    assert "t1" in str(info.value)
    with pytest.raises(SingularLayoutError):
        constraint_matrix(vehicle)


def test_offsets_affine_in_tan_delta_cannot_see_rotation():
    # y_n = 0.1 * tan(delta_n): the omega column is a multiple of the tan column.
    deltas = [45.0, 135.0, 60.0]
    offsets = [0.1 * math.tan(math.radians(d)) for d in deltas]
    body = forward(make_vehicle(deltas, offsets), [0.1, 0.0, 0.05])
    assert not body.omega_observed
    assert all(math.isfinite(v) for v in body.twist)
