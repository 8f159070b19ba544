"""Logs at the edges: ROS 2 CDR for the message dataclasses, MCAP writing, MCAP reading with recovery.

- :mod:`omnifuse.io.ros2_types`: the ROS 2 type names and their ``ros2msg`` schema text.
- :mod:`omnifuse.io.cdr`: CDR bytes <-> :mod:`omnifuse.messages` dataclasses (hand-written, fast).
- :mod:`omnifuse.io.mcap_writer`: :class:`~omnifuse.io.mcap_writer.LogWriter` (zstd chunks, vehicle attachment,
  metadata, crash-safe flushing for live recording).
- :mod:`omnifuse.io.mcap_scan`: the record-level walker (bounded memory, log-time order, damage accounting).
- :mod:`omnifuse.io.mcap_reader`: :func:`~omnifuse.io.mcap_reader.read_log`: ``(role, message)`` by remappable
  topic, the vehicle attachment, the loss report.
- :mod:`omnifuse.io.topics`: ``--topic ROLE=TOPIC``.
- :mod:`omnifuse.io.sinks`: runner sinks (estimates to MCAP; trajectories for metrics).
- :mod:`omnifuse.io.log_info`, :mod:`omnifuse.io.recover`: ``omnifuse log info`` and ``omnifuse log recover``.
"""
