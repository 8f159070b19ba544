"""Issue 13, reproductions 4 and 7 for ``omnifuse live -o``: an existing recording is refused without --force, and
a recording that fails during the run stops the recording, not the estimator; live says so and exits 4 at the end.

The failure is real: the live process runs with a file-size limit (RLIMIT_FSIZE, as a quota would), so the write
that crosses it fails with EFBIG (SIGXFSZ ignored, as the kernel then reports the error to the writer)."""

from __future__ import annotations

import json
import re
import resource
import signal
import subprocess
import sys
import time

from logs_testdata import write_motion_log

from omnifuse.live.recording import EXIT_RECORDING_FAILED

from support import VEHICLES, cli_env, run_omnifuse

VEHICLE = VEHICLES / "paper-omnitrack.toml"


RECORDING_LIMIT = 96 * 1024


def _limit_file_size() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (RECORDING_LIMIT, RECORDING_LIMIT))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def test_a_recording_that_fails_during_the_run_does_not_stop_the_estimator(tmp_path):
    log = write_motion_log(tmp_path / "motion.mcap", duration_s=6.0)
    output = tmp_path / "rec.mcap"
    stderr_path = tmp_path / "live.stderr"
    cmd = [sys.executable, "-m", "omnifuse", "live", "--listen", "udp://127.0.0.1:0", "-o", str(output),
           "--vehicle", str(VEHICLE), "--json", "--quiet", "--max-idle", "1.5"]
    with stderr_path.open("w") as err:
        proc = subprocess.Popen(cmd, env=cli_env(), stdout=subprocess.PIPE, stderr=err, text=True,
                                preexec_fn=_limit_file_size)
    try:
        deadline = time.monotonic() + 60
        while not (match := re.search(r"listening on udp://127\.0\.0\.1:(\d+)", stderr_path.read_text())):
            assert proc.poll() is None and time.monotonic() < deadline, stderr_path.read_text()
            time.sleep(0.05)
        sent = run_omnifuse("send", str(log), "--to", f"udp://127.0.0.1:{match.group(1)}", "--rate", "0",
                            "--json")
        assert sent.returncode == 0, sent.stderr
        stdout, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    stderr = stderr_path.read_text()
    assert proc.returncode == EXIT_RECORDING_FAILED, stderr
    assert "Traceback" not in stderr and "internal error" not in stderr
    assert re.search(r"warning: .*rec\.mcap: cannot write: File too large; the recording stopped here, "
                     r"estimating goes on", stderr), stderr
    summary = json.loads(stdout)
    assert summary["recording_status"]["not_recorded"] > 0
    assert summary["estimates"] == json.loads(sent.stdout)["sent"]["joint_states"]  # every estimate still made
    assert output.stat().st_size <= RECORDING_LIMIT


def test_an_existing_recording_is_kept_unless_force(tmp_path):
    existing = tmp_path / "rec.mcap"
    existing.write_bytes(b"yesterday's run")
    proc = run_omnifuse("live", "--listen", "udp://127.0.0.1:0", "-o", str(existing), "--vehicle", str(VEHICLE),
                        "--duration", "0.1")
    assert proc.returncode == 2 and "already exists; pass --force" in proc.stderr   # on main: overwritten
    assert existing.read_bytes() == b"yesterday's run"
    proc = run_omnifuse("live", "--listen", "udp://127.0.0.1:0", "-o", str(existing), "--vehicle", str(VEHICLE),
                        "--duration", "0.5", "--force", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert existing.read_bytes().startswith(b"\x89MCAP0\r\n")
