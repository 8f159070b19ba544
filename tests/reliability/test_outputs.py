"""Issue 13, reproductions 4, 5 and 7: outputs never destroy an input or an existing file, a device or a symlink's
target is never replaced by rename, and every write error is one clear line with a non-zero exit.

Run as root (CI), so permissions cannot make a write fail: /dev/full gives a real ENOSPC, /proc a real refusal, a
parent that is a regular file a real ENOTDIR. The full-disk and file-size-limit cases run every command in a real
process, as a user runs it; the others run the command line's main in this process (the same code, exit code and
output, without an interpreter's start-up each)."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest
from logs_testdata import write_motion_log
from mcap.reader import make_reader

from support import VEHICLES, run_main, run_omnifuse

FULL = Path("/dev/full")


def _count(path: Path) -> int:
    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages())


def _one_clear_error(proc, *needles: str) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("omnifuse: error: "), proc.stderr
    for needle in needles:
        assert needle in last, last
    return last


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("outputs")
    log = write_motion_log(base / "a.mcap", duration_s=2.0)
    est = base / "est.mcap"
    proc = run_omnifuse("replay", str(log), "-o", str(est), "--quiet")
    assert proc.returncode == 0, proc.stderr
    return {"log": log, "est": est, "base": base}


@pytest.fixture(scope="module")
def scenario(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "short.toml"
    path.write_text(f'vehicle = "{VEHICLES / "paper-omnitrack.toml"}"\nduration_s = 0.3\nseed = 1\n'
                    "[[commands]]\nat_s = 0.0\ntwist = [0.1, 0.0, 0.0]\n")
    return path


def _no_temporaries(folder: Path) -> None:
    assert not [p.name for p in folder.iterdir() if p.name.endswith(".tmp") or ".tmp" in p.suffixes], \
        list(folder.iterdir())


def test_a_hard_link_to_the_input_is_the_input(logs, tmp_path):
    log, est = logs["log"], logs["est"]
    original, original_est = log.read_bytes(), est.read_bytes()
    link = tmp_path / "b.mcap"
    os.link(log, link)
    plot_link = tmp_path / "est.png"
    os.link(est, plot_link)
    cases = [
        ("log", "recover", str(log), str(link)),            # on main: exit 0, a.mcap left at 2996 bytes
        ("replay", str(log), "-o", str(link)),
        ("replay", str(log), "--rrd", str(log)),
        ("replay", str(log), "-o", str(tmp_path / "new.mcap"), "--rrd", str(log)),   # the -o temporary goes too
        ("view", str(log), "--rrd", str(log)),               # on main: overwrote the input, exit 0
        ("view", str(log), "--rrd", str(link)),
        ("evaluate", str(est), "--plot", str(plot_link)),
    ]
    for case in cases:
        _one_clear_error(run_main(*case, "--force"), "would overwrite the input")
    assert log.read_bytes() == original and est.read_bytes() == original_est
    _no_temporaries(tmp_path)
    _no_temporaries(log.parent)


def test_nothing_is_written_into_an_input_bag_directory(logs, tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    inside = bag / "bag_0.mcap"
    inside.write_bytes(logs["log"].read_bytes())
    for out in (inside, bag / "other.mcap"):
        _one_clear_error(run_main("replay", str(bag), "-o", str(out), "--force"), "input directory")
    assert [p.name for p in bag.iterdir()] == ["bag_0.mcap"]
    assert inside.read_bytes() == logs["log"].read_bytes()


def test_an_existing_file_is_replaced_only_with_force(logs, tmp_path, scenario):
    log, est = logs["log"], logs["est"]
    existing = tmp_path / "existing.mcap"
    existing.write_bytes(b"my recording")
    png = tmp_path / "existing.png"
    png.write_bytes(b"my plot")
    for case in [("replay", str(log), "-o", str(existing)), ("replay", str(log), "--rrd", str(existing)),
                 ("log", "recover", str(log), str(existing)), ("view", str(log), "--rrd", str(existing)),
                 ("evaluate", str(est), "--plot", str(png)), ("simulate", str(scenario), "-o", str(existing)),
                 ("live", "--listen", "udp://127.0.0.1:0", "-o", str(existing), "--vehicle",
                  str(VEHICLES / "paper-omnitrack.toml"), "--duration", "0.1")]:
        _one_clear_error(run_main(*case), "already exists", "--force")
    assert existing.read_bytes() == b"my recording" and png.read_bytes() == b"my plot"
    proc = run_main("log", "recover", str(log), str(existing), "--force")
    assert proc.returncode == 0, proc.stderr
    assert _count(existing) == _count(log)
    _no_temporaries(tmp_path)


def test_a_symlink_is_written_through_and_stays_a_link(logs, tmp_path):
    target = tmp_path / "real.mcap"
    target.write_bytes(b"old")
    link = tmp_path / "link.mcap"
    link.symlink_to(target)
    proc = run_main("log", "recover", str(logs["log"]), str(link), "--force")
    assert proc.returncode == 0, proc.stderr
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert _count(target) == _count(logs["log"])
    dangling = tmp_path / "dangling.mcap"
    dangling.symlink_to(tmp_path / "new.mcap")
    proc = run_main("log", "recover", str(logs["log"]), str(dangling))
    assert proc.returncode == 0, proc.stderr
    assert dangling.is_symlink() and _count(tmp_path / "new.mcap") == _count(logs["log"])


@pytest.mark.skipif(not FULL.exists(), reason="needs /dev/full")
def test_a_full_disk_is_one_clear_line_and_the_device_stays(logs, tmp_path, scenario):
    log, est = logs["log"], logs["est"]
    full_png = tmp_path / "full.png"
    full_png.symlink_to(FULL)       # a .png name for a full disk
    cases = [("replay", str(log), "-o", str(FULL)), ("replay", str(log), "--rrd", str(FULL)),
             ("log", "recover", str(log), str(FULL)), ("view", str(log), "--rrd", str(FULL)),
             ("evaluate", str(est), "--plot", str(full_png)), ("simulate", str(scenario), "-o", str(FULL)),
             ("live", "--listen", "udp://127.0.0.1:0", "-o", str(FULL), "--vehicle",
              str(VEHICLES / "paper-omnitrack.toml"), "--duration", "0.1")]
    for case in cases:
        proc = run_omnifuse(*case)
        _one_clear_error(proc, "cannot write", "No space left on device")
        assert "wrote" not in proc.stdout and "drawn" not in proc.stdout, (case, proc.stdout)
        assert stat.S_ISCHR(os.stat(FULL).st_mode)    # on main: simulate -o replaced the device with a file
    assert full_png.is_symlink()


def test_unwritable_places_are_one_clear_line(logs, tmp_path):
    log = logs["log"]
    not_a_dir = tmp_path / "file.txt"
    not_a_dir.write_text("x")
    for out in ("/proc/omnifuse-test.mcap", str(not_a_dir / "x.mcap"), str(tmp_path / "missing" / "x.mcap")):
        _one_clear_error(run_main("log", "recover", str(log), out), out.split("/")[-1])
        _one_clear_error(run_main("replay", str(log), "-o", out), out.split("/")[-1])


def test_empty_paths_and_bad_plot_extensions_are_errors(logs, tmp_path):
    log, est = logs["log"], logs["est"]
    for case in [("replay", str(log), "-o", ""), ("replay", str(log), "--rrd", ""),
                 ("view", str(log), "--rrd", ""), ("evaluate", str(est), "--plot", "")]:
        _one_clear_error(run_main(*case), "empty path")
    _one_clear_error(run_main("evaluate", str(est), "--plot", str(tmp_path / "plot.txt")), ".txt")
    _one_clear_error(run_main("evaluate", str(est), "--plot", str(tmp_path / "plot")), "no extension")
    proc = run_main("evaluate", str(est), "--plot", str(tmp_path / "plot.svg"), "--json")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "plot.svg").read_bytes().lstrip().startswith(b"<?xml")
    assert json.loads(proc.stdout)["plot"] == str(tmp_path / "plot.svg")
    _no_temporaries(tmp_path)


def _limit_file_size() -> None:  # a quota: the write that crosses 20 kB fails with EFBIG (SIGXFSZ ignored)
    import resource
    import signal

    resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def test_a_rerun_file_that_cannot_be_written_is_an_error_not_half_a_file(logs, tmp_path):
    import subprocess
    import sys

    from support import cli_env

    rrd = tmp_path / "limited.rrd"
    for command in (["replay", str(logs["log"]), "--rrd", str(rrd), "--quiet"], ["view", str(logs["log"]), "--rrd",
                                                                                 str(rrd)]):
        proc = subprocess.run([sys.executable, "-m", "omnifuse", *command], capture_output=True, text=True,
                              env=cli_env(), timeout=120, preexec_fn=_limit_file_size)
        assert proc.returncode == 2, proc.stderr          # before: exit 0, "wrote limited.rrd", 20 kB of it
        assert proc.stderr.strip().splitlines()[-1].startswith(f"omnifuse: error: {rrd}: cannot write"), proc.stderr
        assert not rrd.exists()
        _no_temporaries(tmp_path)
