"""The track speeds from sensor_msgs/JointState: the vehicle's track order, other joints ignored (the decoder takes
the message's rates as they are only when they are exactly the tracks in that order)."""

from __future__ import annotations

import math

import numpy as np

from omnifuse.estimator.inputs import JointDecoder
from omnifuse.kinematics import motor_rates_to_track_speeds
from omnifuse.messages import JointState


def test_track_speeds_in_order_reordered_and_beside_other_joints(paper):
    decoder = JointDecoder(paper)
    names = paper.track_names
    rates = tuple(1.0 + i for i in range(len(names)))
    expected = np.asarray(motor_rates_to_track_speeds(rates, paper))
    in_order, _ = decoder.track_speeds(JointState(1, names, (), rates))
    np.testing.assert_allclose(in_order, expected, rtol=1e-15)
    # reversed, and with a non-track joint after the tracks whose rate is not finite: it is not a track
    reordered, reason = decoder.track_speeds(JointState(2, names[::-1], (), rates[::-1]))
    assert reason == ""
    np.testing.assert_allclose(reordered, expected, rtol=1e-15)
    extra, reason = decoder.track_speeds(JointState(3, (*names, "steering"), (), (*rates, math.nan)))
    assert reason == ""
    np.testing.assert_allclose(extra, expected, rtol=1e-15)
    bad, reason = decoder.track_speeds(JointState(4, names, (), (math.nan, *rates[1:])))
    assert bad is None and reason == "not_finite"
    missing, reason = decoder.track_speeds(JointState(5, names[1:], (), rates[1:]))
    assert missing is None and reason == "unknown_names"


def test_the_same_names_again_take_the_short_path_and_a_reused_list_is_read_again(paper):
    decoder = JointDecoder(paper)
    names = tuple(paper.track_names)
    rates = tuple(1.0 + i for i in range(len(names)))
    for k in range(3):  # the same tuple object each time (as the CDR decoder hands it): the same rates
        got, reason = decoder.motor_rates(JointState(k, names, (), rates))
        assert reason == "" and got.tolist() == list(rates)
    assert decoder.motor_rates(JointState(5, names, (), (math.inf, *rates[1:]))) == (None, "not_finite")
    assert decoder.motor_rates(JointState(6, names, (), rates[:-1]))[1] == "wrong_length"
    listed = list(names)  # a list may change between messages: never taken as known
    assert decoder.motor_rates(JointState(7, listed, (), rates))[0].tolist() == list(rates)
    listed.reverse()
    assert decoder.motor_rates(JointState(8, listed, (), rates))[0].tolist() == list(rates[::-1])
    listed[0] = "steering"
    assert decoder.motor_rates(JointState(9, listed, (), rates)) == (None, "unknown_names")
