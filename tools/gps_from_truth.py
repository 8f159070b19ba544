"""Turn a log's ground truth into a GPS track: a copy of the log with ``sensor_msgs/NavSatFix`` on /fix.

    PYTHONPATH=src python tools/gps_from_truth.py datasets/samples/circle.mcap -o /tmp/circle-gps.mcap
    PYTHONPATH=src python tools/gps_from_truth.py IN.mcap -o OUT.mcap --rate 5 --sigma 0.02 --heading-deg 30 \\
        --origin 49.0069 8.4037 115 --invalid 3 --keep-truth

The truth's positions (odom) are rotated by ``--heading-deg`` (odom's x axis points that many degrees north of
east, so a GPS track and odom differ by a rotation as on a real robot), placed at ``--origin`` (latitude,
longitude, altitude) through the WGS-84 tangent plane (:mod:`omnifuse.geodesy`), sampled at ``--rate`` Hz with
Gaussian noise of ``--sigma`` m per axis, and written as fixes with a diagonal covariance (type
DIAGONAL_KNOWN). ``--invalid N`` makes N fixes in the middle invalid (status NO_FIX, NaN position), as a
receiver reports a lost fix. Every other channel is copied; the truth is dropped unless ``--keep-truth``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from omnifuse.config import Topics  # noqa: E402
from omnifuse.errors import OmnifuseError  # noqa: E402
from omnifuse.geodesy import enu_to_geodetic  # noqa: E402
from omnifuse.io.mcap_reader import read_log  # noqa: E402
from omnifuse.io.mcap_writer import LogWriter  # noqa: E402
from omnifuse.messages import (  # noqa: E402
    COVARIANCE_TYPE_DIAGONAL_KNOWN,
    INPUT_ROLES,
    ROLE_GROUND_TRUTH,
    STATUS_NO_FIX,
    NavSatFix,
    NavSatStatus,
    Odometry,
)


def fixes_from_truth(truth: list[Odometry], rate_hz: float, sigma_m: float, heading_deg: float,
                     origin: tuple[float, float, float], invalid: int = 0, seed: int = 0) -> list[NavSatFix]:
    """NavSatFix messages along the truth's positions (see the module docstring)."""
    if not truth:
        raise OmnifuseError("the log has no ground truth to turn into fixes")
    period_ns = round(1e9 / rate_hz)
    picked: list[Odometry] = []
    next_ns = truth[0].stamp_ns
    for msg in truth:
        if msg.stamp_ns >= next_ns:
            picked.append(msg)
            next_ns = msg.stamp_ns + period_ns
    rng = np.random.default_rng(seed)
    h = math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    xy = np.array([m.position[:2] for m in picked])
    enu = np.zeros((len(picked), 3))
    enu[:, 0] = c * xy[:, 0] - s * xy[:, 1] + sigma_m * rng.standard_normal(len(picked))
    enu[:, 1] = s * xy[:, 0] + c * xy[:, 1] + sigma_m * rng.standard_normal(len(picked))
    lat, lon, alt = enu_to_geodetic(enu, *origin)
    var = sigma_m**2
    cov = (var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, 4.0 * var)
    bad = set(range(len(picked) // 2, len(picked) // 2 + invalid))
    out = []
    for k, msg in enumerate(picked):
        if k in bad:
            out.append(NavSatFix(msg.stamp_ns, "gps", NavSatStatus(STATUS_NO_FIX, 1), math.nan, math.nan, math.nan,
                                 cov, COVARIANCE_TYPE_DIAGONAL_KNOWN))
        else:
            out.append(NavSatFix(msg.stamp_ns, "gps", NavSatStatus(0, 1), float(lat[k]), float(lon[k]),
                                 float(alt[k]), cov, COVARIANCE_TYPE_DIAGONAL_KNOWN))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("input", help="a log with /ground_truth/odom")
    parser.add_argument("-o", "--output", required=True, help="the new log")
    parser.add_argument("--topic", default="/fix", help="NavSatFix topic (default: %(default)s)")
    parser.add_argument("--rate", type=float, default=5.0, help="fixes per second (default: %(default)s)")
    parser.add_argument("--sigma", type=float, default=0.02, help="noise per axis [m] (default: %(default)s)")
    parser.add_argument("--heading-deg", type=float, default=30.0, help="odom x axis, degrees north of east")
    parser.add_argument("--origin", type=float, nargs=3, default=(49.0069, 8.4037, 115.0),
                        metavar=("LAT", "LON", "ALT"), help="the start's position (default: %(default)s)")
    parser.add_argument("--invalid", type=int, default=0, help="fixes to mark as lost (NO_FIX, NaN)")
    parser.add_argument("--keep-truth", action="store_true", help="copy /ground_truth/odom as well")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        if Path(args.output).resolve() == Path(args.input).resolve():
            raise OmnifuseError(f"{args.output}: would overwrite the input")
        topics = Topics()
        log = read_log(args.input, topics, roles=INPUT_ROLES)
        vehicle = log.vehicle() if log.vehicle_toml is not None else None
        messages = list(log.messages())
        truth = [m for r, m in messages if r == ROLE_GROUND_TRUTH]
        fixes = fixes_from_truth(truth, args.rate, args.sigma, args.heading_deg, tuple(args.origin),  # type: ignore[arg-type]
                                 args.invalid, args.seed)
        with LogWriter(args.output, vehicle=vehicle) as writer:
            for role, msg in messages:
                if role != ROLE_GROUND_TRUTH or args.keep_truth:
                    writer.write(getattr(topics, role), msg)
            for fix in fixes:
                writer.write(args.topic, fix)
    except OmnifuseError as exc:
        print(f"gps_from_truth: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.output}: {len(fixes)} fixes on {args.topic} ({args.invalid} invalid)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
