"""Logs at the edges: ROS 2 CDR for the message dataclasses, MCAP writing, MCAP reading with recovery.

- :mod:`omnifuse.io.ros2_types`: the ROS 2 type names and their ``ros2msg`` schema text.
- :mod:`omnifuse.io.cdr`: CDR bytes <-> :mod:`omnifuse.messages` dataclasses (hand-written, fast).
- :mod:`omnifuse.io.mcap_writer`: :class:`~omnifuse.io.mcap_writer.LogWriter`.
"""
