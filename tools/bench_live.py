"""Benchmark ``omnifuse live`` over loopback, beside a bare UDP echo over the same kind of sockets, in one run.

1. Latency at 1 kHz input: the client sends joint-state datagrams every 1 ms and times each one until the
   estimate with its stamp comes back (``--estimate-to``); the baseline times the same datagrams through a bare
   Python UDP echo process. Printed: p50 and p99 [us] of both, and their ratio.
2. CPU share at 300 Hz input (joint states and IMU, 300 Hz each): the process CPU time (user + system, from
   /proc) over the wall time of the sending phase, start-up excluded, for ``omnifuse live`` and for the echo.

Targets (issue 6): p99 under 2 ms, under 25 % of one core at 300 Hz.

    PYTHONPATH=src python tools/bench_live.py [--seconds 5] [--vehicle datasets/vehicles/paper-omnitrack.toml]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from omnifuse.geometry import quat_from_rpy
from omnifuse.kinematics import inverse, track_speeds_to_motor_rates
from omnifuse.live import datagram as dg
from omnifuse.messages import ZERO9, Imu, JointState
from omnifuse.vehicle import Vehicle, load_vehicle

REPO = Path(__file__).resolve().parents[1]
LOW_LATENCY_CONFIG = "[filter]\nreorder_window_s = 0.0\nestimate_rate_hz = 0.0\n"
ECHO = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
reply = ("127.0.0.1", int(sys.argv[1]))
while True:
    data, _ = s.recvfrom(65536)
    s.sendto(data, reply)
"""


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process [s], from /proc/PID/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Client:
    """Sends paced datagrams to ``target`` and times the replies (matched by stamp_ns) on its own socket."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.ctx = dg.Context(joint_names=vehicle.track_names)
        self.rates = tuple(track_speeds_to_motor_rates(inverse(vehicle, 0.2, 0.1, 0.3), vehicle).tolist())
        self.reply = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.reply.bind(("127.0.0.1", 0))
        self.reply.settimeout(0.2)
        self.port = self.reply.getsockname()[1]
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sent_at: dict[int, float] = {}
        self.latencies: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()
        self.seq = 0
        self.stamp = 1_000_000_000

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.reply.recv(2048)
            except TimeoutError:
                continue
            now = time.perf_counter()
            stamp = int.from_bytes(data[8:16], "little", signed=True)
            sent = self.sent_at.pop(stamp, None)
            if sent is not None:
                self.latencies.append(now - sent)

    def run(self, target: tuple[str, int], rate_hz: float, seconds: float, with_imu: bool = False,
            timed: bool = True) -> int:
        """Send joint states (and IMU) at ``rate_hz`` for ``seconds``; returns the datagrams sent."""
        period = 1.0 / rate_hz
        t_next = time.perf_counter()
        end = t_next + seconds
        n = 0
        while t_next < end:
            while (now := time.perf_counter()) < t_next:
                if t_next - now > 0.0003:
                    time.sleep(t_next - now - 0.0002)
            self.stamp += int(period * 1e9)
            if with_imu:
                imu = Imu(self.stamp, "base_link", quat_from_rpy(0.0, 0.0, 0.3 * n * period), ZERO9,
                          (0.0, 0.0, 0.3), ZERO9, (0.0, 0.0, 9.81), ZERO9)
                self.out.sendto(dg.encode_imu(imu, self.seq, self.ctx), target)
                self.seq += 1
            data = dg.encode_joint_state(JointState(self.stamp, self.vehicle.track_names, (), self.rates), self.seq,
                                         self.ctx)
            self.seq += 1
            if timed:
                self.sent_at[self.stamp] = time.perf_counter()
            self.out.sendto(data, target)
            n += 1
            t_next += period
        time.sleep(0.2)  # the last replies
        return n

    def take(self) -> np.ndarray:
        out = np.asarray(self.latencies) * 1e6
        self.latencies = []
        self.sent_at.clear()
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1)
        self.reply.close()
        self.out.close()


def start_echo(reply_port: int) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, "-c", ECHO, str(reply_port)], stdout=subprocess.PIPE, text=True)
    return proc, int(proc.stdout.readline())  # type: ignore[union-attr]


def start_live(vehicle_path: Path, reply_port: int, config: str | None, out: Path) -> tuple[subprocess.Popen, int]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=str(REPO / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "omnifuse", "live", "--listen", f"udp://127.0.0.1:{port}", "-o", str(out),
           "--vehicle", str(vehicle_path), "--estimate-to", f"udp://127.0.0.1:{reply_port}", "--json"]
    if config:
        cmd += ["--config", config]
    log = out.with_suffix(".stderr")
    with log.open("w") as err:  # a file, not a pipe: a full pipe would stall the process under test
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=err, text=True)
    deadline = time.monotonic() + 60
    while "listening" not in log.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"omnifuse live did not start: {log.read_text()}")
        time.sleep(0.05)
    return proc, port


def warm_up(client: Client, target: tuple[str, int], name: str, max_rounds: int = 30) -> None:
    """Send at 1 kHz in 1 s rounds until every datagram of a round gets its reply within 20 ms (JIT, caches)."""
    for i in range(max_rounds):
        sent = client.run(target, 1000, 1.0)
        lat = client.take()
        print(f"{name}: warm-up round {i + 1}: {len(lat)}/{sent} replies, max {lat.max() if len(lat) else 0:.0f} us",
              file=sys.stderr)
        if len(lat) == sent and lat.max() < 20_000:
            return
    raise SystemExit(f"{name}: did not settle after {max_rounds} s of warm-up")


def pct(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else math.nan


def plot(samples: dict[str, np.ndarray], path: str) -> None:
    """Histograms of the round-trip latency [us], log-spaced bins, p50/p99 marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    bins = np.geomspace(10, 1e5, 80)
    for (name, values), color in zip(samples.items(), ("tab:gray", "tab:blue"), strict=False):
        label = "bare UDP echo" if name == "echo" else "omnifuse live"
        ax.hist(values, bins=bins, alpha=0.6, color=color,
                label=f"{label}: p50 {pct(values, 50):.0f} us, p99 {pct(values, 99):.0f} us")
        for q, style in ((50, "-"), (99, "--")):
            ax.axvline(pct(values, q), color=color, linestyle=style, linewidth=1)
    ax.axvline(2000, color="tab:red", linewidth=1, label="target p99 2 ms")
    ax.set_xscale("log")
    ax.set_xlabel("measurement in -> estimate out over loopback [us], 1 kHz input")
    ax.set_ylabel("datagrams")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}", file=sys.stderr)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="length of each phase [s]")
    parser.add_argument("--vehicle", default=str(REPO / "datasets/vehicles/paper-omnitrack.toml"))
    parser.add_argument("--config", help="estimator config for omnifuse live (default: reorder_window_s = 0 and "
                        "estimate_rate_hz = 0, one estimate per joint state, released at once)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--plot", metavar="PNG", help="also draw the two latency distributions")
    args = parser.parse_args()
    vehicle = load_vehicle(args.vehicle)
    client = Client(vehicle)
    results: dict[str, dict[str, float]] = {}
    samples: dict[str, np.ndarray] = {}
    with tempfile.TemporaryDirectory() as tmp:
        if args.config is None:
            args.config = str(Path(tmp) / "low-latency.toml")
            Path(args.config).write_text(LOW_LATENCY_CONFIG)
        for name in ("echo", "live"):
            if name == "echo":
                proc, port = start_echo(client.port)
            else:
                proc, port = start_live(Path(args.vehicle), client.port, args.config, Path(tmp) / "bench.mcap")
            target = ("127.0.0.1", port)
            warm_up(client, target, name)
            print(f"{name}: latency at 1 kHz for {args.seconds:g} s", file=sys.stderr)
            sent = client.run(target, 1000, args.seconds)
            lat = client.take()
            samples[name] = lat
            print(f"{name}: CPU at 300 Hz (joint states + IMU) for {args.seconds:g} s", file=sys.stderr)
            cpu0, wall0 = cpu_seconds(proc.pid), time.perf_counter()
            client.run(target, 300, args.seconds, with_imu=True, timed=False)
            cpu_share = (cpu_seconds(proc.pid) - cpu0) / (time.perf_counter() - wall0)
            client.take()
            results[name] = {"sent": sent, "replies": len(lat), "p50_us": pct(lat, 50), "p99_us": pct(lat, 99),
                             "max_us": float(lat.max()) if len(lat) else math.nan, "cpu_share_300hz": cpu_share}
            proc.send_signal(signal.SIGTERM)
            stdout, _ = proc.communicate(timeout=30)
            if name == "live":
                summary = json.loads(stdout)
                results[name]["dropped_queue_full"] = summary["queue"]["dropped_queue_full"]
                results[name]["internal_p50_us"] = summary["latency"].get("p50_us", math.nan)
                results[name]["internal_p99_us"] = summary["latency"].get("p99_us", math.nan)
    client.close()
    echo, live = results["echo"], results["live"]
    if args.plot:
        plot(samples, args.plot)
    if args.json:
        print(json.dumps(results, indent=2))
        return
    print(f"{'':28}{'UDP echo':>12}{'omnifuse live':>15}{'ratio':>8}")
    for key, label in (("p50_us", "latency p50 at 1 kHz [us]"), ("p99_us", "latency p99 at 1 kHz [us]"),
                       ("cpu_share_300hz", "CPU share at 300 Hz")):
        print(f"{label:28}{echo[key]:12.3f}{live[key]:15.3f}{live[key] / echo[key]:8.1f}")
    print(f"replies {live['replies']}/{live['sent']} (echo {echo['replies']}/{echo['sent']}), "
          f"queue drops {live['dropped_queue_full']}; inside live (arrival to estimate, whole run incl. warm-up) "
          f"p50 {live['internal_p50_us']:.0f} us, p99 {live['internal_p99_us']:.0f} us\n"
          f"targets: p99 < 2000 us, CPU < 0.25")


if __name__ == "__main__":
    main()
