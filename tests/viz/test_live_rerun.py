"""``omnifuse live --connect``: a live run streamed to the bundled Rerun viewer, checked in what it saved."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

from rerun.chunk import RrdReader

from omnifuse.live import datagram as dg
from omnifuse.live.sender import DatagramSender, stream
from omnifuse.messages import ROLE_GROUND_TRUTH

from support import VEHICLES, cli_env


def test_live_streams_to_a_viewer(rerun_viewer, vehicle, drive, tmp_path: Path) -> None:
    url, stop = rerun_viewer()
    err = tmp_path / "live.stderr"
    with err.open("w") as stderr:
        live = subprocess.Popen([sys.executable, "-m", "omnifuse", "live", "--listen", "udp://127.0.0.1:0", "-o",
                                 str(tmp_path / "live.mcap"), "--vehicle", str(VEHICLES / "paper-omnitrack.toml"),
                                 "--connect", url, "--max-idle", "1.0", "--json"],
                                env=cli_env(), stdout=subprocess.PIPE, stderr=stderr, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (match := re.search(r"listening on udp://127\.0\.0\.1:(\d+)", err.read_text())):
            assert live.poll() is None and time.monotonic() < deadline, err.read_text()
            time.sleep(0.05)
        sender = DatagramSender("127.0.0.1", int(match.group(1)), dg.Context(joint_names=vehicle.track_names))
        inputs = [(r, m) for r, m in drive(vehicle, seconds=2.0) if r != ROLE_GROUND_TRUTH]
        stream(inputs, sender, rate=4.0)
        sender.close()
        stdout, _ = live.communicate(timeout=60)
    finally:
        if live.poll() is None:
            live.kill()
    assert live.returncode == 0, err.read_text()
    summary = json.loads(stdout)
    rows: Counter = Counter()
    for chunk in RrdReader(str(stop())).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] += chunk.num_rows
    assert rows["/world/estimate"] == summary["run"]["estimates"] == summary["rerun"]["estimates"] > 0
    assert rows["/plots/gyro/z"] == 200
    assert rows["/plots/track_speed/track_2/measured"] == 200
