"""What a log holds (``omnifuse log info``): channels, types, counts, rates, duration, gaps, attachments, metadata."""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omnifuse.io.mcap_reader import LossReport
from omnifuse.io.mcap_scan import McapWalker
from omnifuse.io.ros2_types import normalise_type_name

GAP_FACTOR = 5.0
"""An interval longer than this many mean periods of its channel counts as a gap."""
GAPS_LISTED = 5


@dataclass
class _ChannelStats:
    count: int = 0
    first: int | None = None
    last: int | None = None
    max_interval: int = 0


def log_info(path: str | Path) -> dict[str, Any]:
    """Walk the whole log (raw, without decoding) and describe it; works on damaged files."""
    with McapWalker(path) as walker:
        index = walker.index
        stats: dict[int, _ChannelStats] = {}
        for log_time, channel_id, _data in walker.messages():
            s = stats.get(channel_id)
            if s is None:
                s = stats[channel_id] = _ChannelStats(first=log_time)
            if s.last is not None:
                step = log_time - s.last
                if step > s.max_interval:
                    s.max_interval = step
            s.last = log_time
            s.count += 1
        loss = LossReport.from_index(index, sum(index.message_counts.values()))
        # A second pass over the channels whose longest interval is a gap: count the gaps, keep the longest.
        suspicious = {cid for cid, s in stats.items() if _is_gap(s, s.max_interval)}
        gap_counts: dict[int, int] = dict.fromkeys(suspicious, 0)
        longest: dict[int, list[tuple[int, int]]] = {cid: [] for cid in suspicious}
        last: dict[int, int] = {}
        if suspicious:
            for log_time, channel_id, _data in walker.messages(lambda c: c.id in suspicious):
                previous = last.get(channel_id)
                last[channel_id] = log_time
                if previous is not None and _is_gap(stats[channel_id], log_time - previous):
                    gap_counts[channel_id] += 1
                    heap = longest[channel_id]
                    item = (log_time - previous, previous)
                    if len(heap) < GAPS_LISTED:
                        heapq.heappush(heap, item)
                    else:
                        heapq.heappushpop(heap, item)
        channels = []
        all_first = min((s.first for s in stats.values() if s.first is not None), default=None)
        all_last = max((s.last for s in stats.values() if s.last is not None), default=None)
        for cid, channel in sorted(index.channels.items()):
            s = stats.get(cid, _ChannelStats())
            span = ((s.last or 0) - (s.first or 0)) * 1e-9
            gaps = [{"at_s": (start - (s.first or 0)) * 1e-9, "length_s": length * 1e-9}
                    for length, start in sorted(longest.get(cid, []), reverse=True)]
            channels.append({
                "topic": channel.topic, "type": normalise_type_name(index.schema_name(cid)),
                "encoding": channel.message_encoding, "count": s.count,
                "rate_hz": (s.count - 1) / span if span > 0 else None,
                "first_s": None if s.first is None or all_first is None else (s.first - all_first) * 1e-9,
                "last_s": None if s.last is None or all_first is None else (s.last - all_first) * 1e-9,
                "max_interval_s": s.max_interval * 1e-9, "gaps": gap_counts.get(cid, 0), "longest_gaps": gaps,
            })
        chunks = index.chunk_indexes
        return {
            "file": str(path), "size_bytes": index.file_size, "profile": walker.profile,
            "messages": sum(s.count for s in stats.values()),
            "start_ns": all_first, "end_ns": all_last,
            "duration_s": (all_last - all_first) * 1e-9 if all_first is not None and all_last is not None else 0.0,
            "channels": channels,
            "chunks": len(chunks) if index.has_summary else None,
            "compression": sorted({c.compression or "none" for c in chunks}) if index.has_summary else None,
            "attachments": [{"name": a.name, "media_type": a.media_type, "size_bytes": len(a.data)}
                            for a in index.attachments],
            "metadata": {m.name: dict(m.metadata) for m in index.metadata},
            "summary_present": index.has_summary,
            "loss": loss.to_dict(),
        }


def _mean_period(s: _ChannelStats) -> float:
    if s.count < 3 or s.first is None or s.last is None:
        return 0.0
    return (s.last - s.first) / (s.count - 1)


def _is_gap(s: _ChannelStats, interval: int) -> bool:
    period = _mean_period(s)
    return period > 0 and interval > GAP_FACTOR * period

