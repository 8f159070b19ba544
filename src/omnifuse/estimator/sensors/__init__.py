"""One unit per sensor: its measurement model, noise policy, gate, counters and diagnostics in one module.

- :mod:`.tracks`: the track encoders (paper Eqs. 1-2 and the omni-track constraint of docs/contract.md);
- :mod:`.imu`: the IMU's gyro rate and absolute yaw (mounting, alignment, re-alignment, gravity check);
- :mod:`.twist`: a body-twist source (nav_msgs/Odometry of a robot without tracks);
- :mod:`.at_rest`: the zero-velocity and zero-rotation pseudo-measurements the tracks make (the latter's sigma
  from :mod:`.yaw_evidence`: the tracks' "no rotation" measured against the gyro).

Every unit that consumes messages is a :class:`~.base.SensorUnit`; what they share (the filter core, the
counters, the latest gyro reading, the sensors' health) is a :class:`~.base.Shared`.
"""
