"""The Rerun view in a real browser: a replay's recording, served by the bundled rerun binary on loopback and
opened in headless Chromium, draws the 3D view and every time-series panel; an empty recording does not."""

from __future__ import annotations

from pathlib import Path

import pytest
import rerun as rr

from omnifuse.vehicle import Vehicle
from omnifuse.viz.drawn import REGIONS, blank_regions, is_loading_screen, view_content
from omnifuse.viz.rerun_sink import blueprint
from omnifuse.viz.web_view import find_chromium, screenshot_recording

from support import run_omnifuse

pytestmark = pytest.mark.skipif(find_chromium() is None,
                                reason="chromium is not installed (apt-get install chromium; .ci/run installs it)")

# a small window renders faster with SwiftShader; the regions are fractions of it
WIDTH, HEIGHT = 1000, 700


def test_a_replay_draws_the_3d_view_and_every_panel(synthetic_log: Path, tmp_path: Path) -> None:
    recording = tmp_path / "replay.rrd"
    result = run_omnifuse("replay", str(synthetic_log), "--rrd", str(recording))
    assert result.returncode == 0, result.stderr
    shot = screenshot_recording(recording, width=WIDTH, height=HEIGHT)
    (tmp_path / "replay.png").write_bytes(shot.png)
    assert shot.rgb.shape == (HEIGHT, WIDTH, 3)
    assert shot.settled, f"the view kept changing for {shot.seconds:.0f} s"
    assert blank_regions(shot.rgb) == [], [(r.name, r.coloured_fraction, r.distinct_colours)
                                           for r in view_content(shot.rgb)]


def test_an_empty_recording_is_reported_blank(tmp_path: Path, vehicle: Vehicle) -> None:
    """The same layout with no data: the viewer loads (not the loading page), yet every region is blank."""
    recording = tmp_path / "empty.rrd"
    rec = rr.RecordingStream("omnifuse", recording_id="empty")
    rec.save(str(recording))
    rec.send_blueprint(blueprint(vehicle))
    rec.flush()
    rec.disconnect()
    shot = screenshot_recording(recording, width=WIDTH, height=HEIGHT)
    (tmp_path / "empty.png").write_bytes(shot.png)
    assert shot.settled and not is_loading_screen(shot.rgb)
    assert blank_regions(shot.rgb) == list(REGIONS)
