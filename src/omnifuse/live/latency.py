"""Processing latency on the host: from a datagram's arrival to its estimate leaving the pipeline (a sink)."""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np

from omnifuse.estimator import Estimate
from omnifuse.live.source import LiveSource
from omnifuse.messages import Message


class LatencySink:
    """Records arrival-to-estimate time of the newest input for each estimate (last ``keep`` samples only)."""

    def __init__(self, source: LiveSource, keep: int = 100_000) -> None:
        self.source = source
        self.samples_s: deque[float] = deque(maxlen=keep)

    def on_input(self, role: str, msg: Message) -> None:
        pass

    def on_estimate(self, estimate: Estimate) -> None:
        if self.source.last_arrival_s:
            self.samples_s.append(time.perf_counter() - self.source.last_arrival_s)

    def close(self) -> None:
        pass

    def counts(self) -> dict[str, Any]:
        if not self.samples_s:
            return {"samples": 0}
        us = np.asarray(self.samples_s) * 1e6
        return {"samples": len(us), "p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
                "max_us": float(us.max())}
