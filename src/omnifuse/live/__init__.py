"""Live estimation on the robot: the UDP datagram format, the receiver (a bounded source), the sender."""
