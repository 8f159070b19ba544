"""``omnifuse kinematics forward|inverse``: the omni-track kinematic model on a vehicle description."""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

from omnifuse.cli.output import add_json_flag, emit
from omnifuse.errors import OmnifuseError

if TYPE_CHECKING:
    from omnifuse.vehicle import Vehicle


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "kinematics", help="forward and inverse omni-track kinematics",
        description="Body twist from track speeds (forward) or track speeds from a body twist (inverse), "
        "in base_link (REP-103: x forward, y left), SI units.",
    )
    sub = parser.add_subparsers(title="directions", metavar="DIRECTION", required=True,
                                parser_class=type(parser))
    fwd = sub.add_parser("forward", help="track speeds [m/s] -> body twist (v_x, v_y, omega)")
    fwd.add_argument("--vehicle", required=True, help="vehicle description (TOML)")
    fwd.add_argument("--track-speeds", required=True, nargs="+", type=float, metavar="S",
                     help="one track speed [m/s] per track, in the description's order")
    fwd.add_argument("--speed-sigma", nargs="+", type=float, default=[0.01], metavar="SIGMA",
                     help="track speed noise [m/s], one value or one per track (weights; default 0.01)")
    add_json_flag(fwd)
    fwd.set_defaults(run=run_forward)
    inv = sub.add_parser("inverse", help="body twist -> track speeds [m/s] and motor rates [rad/s]")
    inv.add_argument("--vehicle", required=True, help="vehicle description (TOML)")
    inv.add_argument("--twist", required=True, nargs=3, type=float, metavar=("VX", "VY", "OMEGA"),
                     help="body twist: v_x [m/s], v_y [m/s], omega [rad/s]")
    add_json_flag(inv)
    inv.set_defaults(run=run_inverse)


def _tracked(path: str) -> Vehicle:
    from omnifuse.vehicle import load_vehicle

    vehicle = load_vehicle(path)
    if vehicle.is_twist_source:
        raise OmnifuseError(f"{path}: describes no tracks (a twist-source robot): no track kinematics to compute")
    return vehicle


def _finite(values: list[float], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise OmnifuseError(f"{what} must be finite numbers, got {values}")


def _clean(value: float) -> float:
    """Round away floating-point dust (1e-12 m/s is far below any encoder's resolution)."""
    return round(float(value), 12) + 0.0


def run_forward(args: argparse.Namespace) -> int:
    vehicle = _tracked(args.vehicle)
    n = len(vehicle.tracks)
    if len(args.track_speeds) != n:
        raise OmnifuseError(
            f"{args.vehicle}: {vehicle.name} has {n} tracks ({', '.join(vehicle.track_names)}), "
            f"got {len(args.track_speeds)} track speeds"
        )
    _finite(args.track_speeds, "--track-speeds")
    if len(args.speed_sigma) not in (1, n) or not all(s > 0 and math.isfinite(s) for s in args.speed_sigma):
        raise OmnifuseError(f"--speed-sigma takes one positive value or {n} (one per track)")
    sigma = args.speed_sigma[0] if len(args.speed_sigma) == 1 else args.speed_sigma
    from omnifuse.kinematics import forward

    body = forward(vehicle, args.track_speeds, sigma)
    result = {
        "v_x": _clean(body.v_x), "v_y": _clean(body.v_y), "omega": _clean(body.omega),
        "residual": _clean(body.residual),
        "track_residuals": {n: _clean(r) for n, r in zip(vehicle.track_names, body.track_residuals, strict=True)},
        "omega_observed": body.omega_observed,
        "covariance": body.covariance.tolist(),
    }
    note = "" if body.omega_observed else "  (omega not observable with this layout: assumed 0)"
    text = (
        f"vehicle {vehicle.name}: {n} tracks\n"
        f"v_x   = {body.v_x: .6f} m/s\nv_y   = {body.v_y: .6f} m/s\nomega = {body.omega: .6f} rad/s{note}\n"
        f"residual = {body.residual:.6f} m/s (how much the tracks disagree)"
    )
    emit(result, args.json, text)
    return 0


def run_inverse(args: argparse.Namespace) -> int:
    vehicle = _tracked(args.vehicle)
    _finite(list(args.twist), "--twist")
    from omnifuse.kinematics import inverse, track_speeds_to_motor_rates

    speeds = inverse(vehicle, *args.twist)
    rates = track_speeds_to_motor_rates(speeds, vehicle)
    result = {
        "track_speeds": [_clean(s) for s in speeds],
        "motor_rates": [_clean(r) for r in rates],
        "tracks": list(vehicle.track_names),
    }
    rows = [f"{name:>12}  {s: .6f} m/s  {r: .6f} rad/s" for name, s, r in zip(vehicle.track_names, speeds, rates,
                                                                               strict=True)]
    emit(result, args.json, f"vehicle {vehicle.name}: track speed, motor rate\n" + "\n".join(rows))
    return 0
