"""The paper's multibody experiment in MuJoCo: Fieden (2025) Section 2.3, Tables 5 and 6, reproduced.

Each run (Section 2.2): 1 s of settling with the tracks held (q_n = 0), then 1 s of motion with the
displacements q_n(t) = q_dot_n * t rising linearly (q_1 = q_3, q_2 = q_4, a pure translation). Point R's end
position RS (paper frame, mm, from its position at the start of the motion) is compared with the kinematic RK of
Eq. 11 (:func:`omnifuse.paper.module_position`) as ``e = |RS - RK| / |RK|`` (the paper's e, recomputed from RS
and the exact RK, since the paper's printed Table 5 has misprints: see ``data/paper-tables.json``).

- Table 5: the 9 cases of Tables 2-4 (roller sets delta_1/delta_2 = 45/135, 30/150, 30/135; track speeds
  q_dot_1/q_dot_2 = 100/-100, 100/0, 100/50 mm/s), 100 kg.
- Table 6: case 1 at a total mass of 60, 80, 100 and 120 kg (body k takes the difference).

This module runs the experiment and computes its statistics; :mod:`omnifuse.sim.paper_report` formats them and
``omnifuse simulate paper [--json]`` prints them (its ``--transient``, ``--timestep-study``, ``--sensitivity``
and ``--plot`` run the studies of :mod:`omnifuse.sim.paper_studies`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from typing import Any

from omnifuse.geometry import yaw_from_quat
from omnifuse.paper import module_position
from omnifuse.sim.paper_model import PaperModelParams, paper_model_xml

Progress = Callable[[str], None]

SETTLE_S = 1.0
MOTION_S = 1.0
MASSES_KG = (60.0, 80.0, 100.0, 120.0)


@dataclass(frozen=True, slots=True)
class PaperCase:
    """One row of Tables 2-4: roller angles delta_1, delta_2 [deg] and track speeds q_dot_1, q_dot_2 [mm/s]."""

    id: int
    delta1: float
    delta2: float
    qdot1: float
    qdot2: float

    @property
    def deltas_deg(self) -> tuple[float, float, float, float]:
        """delta_1..delta_4: module P34 copies module L12 (delta_3 = delta_1, delta_4 = delta_2)."""
        return (self.delta1, self.delta2, self.delta1, self.delta2)

    @property
    def roller_set(self) -> str:
        return f"{self.delta1:g}/{self.delta2:g}"


@dataclass(frozen=True, slots=True)
class RunResult:
    """Point R's displacement over the motion second, paper frame [mm]; ``diverged`` if MuJoCo went unstable."""

    rx_mm: float
    ry_mm: float
    yaw_deg: float
    """Body k's yaw at the end of the motion (the kinematics assumes none)."""
    diverged: bool
    trace: tuple[tuple[float, float, float, float], ...] = ()
    """(t [s] from the start of the motion, R_x [mm], R_y [mm], yaw [deg]) after every step, when asked for."""


def load_paper_tables() -> dict[str, Any]:
    """The paper's cases and printed tables (``omnifuse/data/paper-tables.json``)."""
    text = resources.files("omnifuse").joinpath("data/paper-tables.json").read_text(encoding="utf-8")
    return json.loads(text)


def paper_cases(tables: dict[str, Any] | None = None) -> list[PaperCase]:
    """The 9 cases of Section 2.3 / Tables 2-4, in the paper's order."""
    tables = tables or load_paper_tables()
    return [
        PaperCase(id=c["id"], delta1=c["delta1"], delta2=c["delta2"], qdot1=c["qdot1"], qdot2=c["qdot2"])
        for c in tables["kinematic_cases"]
    ]


def excitation(t: float, ramp_s: float = 0.0) -> tuple[float, float]:
    """The drive profile as multiples of q_dot_n: (q_n / q_dot_n [s], speed / q_dot_n) at time t of the motion.

    ``ramp_s = 0`` is the paper's linear excitation q_n = q_dot_n t (a step in speed); otherwise the speed rises
    linearly over ``ramp_s`` and q_n = q_dot_n (t - ramp_s / 2) after it.
    """
    if ramp_s <= 0.0:
        return t, 1.0  # the speed steps to q_dot_n at t = 0
    if t < ramp_s:
        return t * t / (2.0 * ramp_s), t / ramp_s
    return t - ramp_s / 2.0, 1.0


def kinematic_end_position(case: PaperCase, motion_s: float = MOTION_S, ramp_s: float = 0.0) -> tuple[float, float]:
    """RK: Eq. 11 with the track displacements q_n driven for ``motion_s`` (mm)."""
    s, _ = excitation(motion_s, ramp_s)
    pos = module_position(case.delta1, case.delta2, case.qdot1 * s, case.qdot2 * s)
    return pos.x, pos.y


def position_error_percent(rs: tuple[float, float], rk: tuple[float, float]) -> float:
    """The paper's e = |RS - RK| / |RK| in percent (Section 3)."""
    return 100.0 * math.hypot(rs[0] - rk[0], rs[1] - rk[1]) / math.hypot(*rk)


def _yaw_deg(wxyz: Sequence[float]) -> float:
    """Yaw [deg] of a MuJoCo free joint's quaternion (w, x, y, z)."""
    w, x, y, z = wxyz
    return math.degrees(yaw_from_quat((x, y, z, w)))


@contextmanager
def _captured_mujoco_warnings() -> Iterator[list[str]]:
    """Collect MuJoCo's warnings (e.g. an unstable step) instead of letting it print them; restore after."""
    import mujoco

    caught: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(caught.append)
    try:
        yield caught
    finally:
        mujoco.set_mju_user_warning(previous)


def simulate_case(
    case: PaperCase,
    params: PaperModelParams | None = None,
    settle_s: float = SETTLE_S,
    motion_s: float = MOTION_S,
    trace: bool = False,
) -> RunResult:
    """One ADAMS-like run: settle with q = 0, then drive q_n(t) = q_dot_n * t; return R's displacement.

    Actuator drive: each step sets the position actuators to q_n(t) and the velocity feed-forward to q_dot_n,
    taken at the step's start (the excitation rises linearly from 0 with a step in speed, as in the paper).
    Equality drive: each step moves the constraint's target to q_n at the step's end. With ``trace``, the result
    also holds R's displacement and body k's yaw after every step of the motion.
    """
    import mujoco
    import numpy as np

    p = params or PaperModelParams()
    model = mujoco.MjModel.from_xml_string(paper_model_xml(case.deltas_deg, p))
    data = mujoco.MjData(model)
    rates = np.array([case.qdot1, case.qdot2, case.qdot1, case.qdot2]) / 1000.0  # m/s
    if p.drive == "actuator":
        pos_ids = [model.actuator(f"pos{n}").id for n in range(1, 5)]
        vel_ids = [model.actuator(f"vel{n}").id for n in range(1, 5)]
    else:
        eq_ids = [model.equality(f"drive{n}").id for n in range(1, 5)]
    bad = mujoco.mjtWarning.mjWARN_BADQACC
    dt = model.opt.timestep
    n_settle, n_motion = round(settle_s / dt), round(motion_s / dt)
    samples: list[tuple[float, float, float, float]] = []
    with _captured_mujoco_warnings():
        mujoco.mj_step(model, data, nstep=n_settle)
        start = data.qpos[:2].copy()
        t0 = data.time
        for _ in range(n_motion):
            tau = data.time - t0
            if p.drive == "actuator":
                q, v = excitation(tau, p.speed_ramp_s)
                data.ctrl[pos_ids] = rates * q
                data.ctrl[vel_ids] = rates * v
            else:
                model.eq_data[eq_ids, 0] = rates * excitation(tau + dt, p.speed_ramp_s)[0]
            mujoco.mj_step(model, data)
            if data.warning[bad].number:
                break
            if trace:
                d = (data.qpos[:2] - start) * 1000.0
                samples.append((data.time - t0, float(d[0]), float(d[1]), _yaw_deg(data.qpos[3:7])))
    if data.warning[bad].number or not np.all(np.isfinite(data.qpos)):
        return RunResult(math.nan, math.nan, math.nan, True)
    disp = (data.qpos[:2] - start) * 1000.0
    return RunResult(float(disp[0]), float(disp[1]), _yaw_deg(data.qpos[3:7]), False, tuple(samples))


def _compare_run(case: PaperCase, params: PaperModelParams, printed: Sequence[float]) -> dict[str, Any]:
    """Simulate ``case``; compare RS with RK, and the paper's printed RS with the paper's exact RK (no ramp)."""
    rs = simulate_case(case, params)
    rk = kinematic_end_position(case, MOTION_S, params.speed_ramp_s)
    e = math.nan if rs.diverged else position_error_percent((rs.rx_mm, rs.ry_mm), rk)
    paper_rs = (float(printed[1]), float(printed[2]))
    return {
        "RxS": rs.rx_mm,
        "RyS": rs.ry_mm,
        "RxK": rk[0],
        "RyK": rk[1],
        "e_percent": e,
        "paper_RxS": paper_rs[0],
        "paper_RyS": paper_rs[1],
        "paper_e_percent": position_error_percent(paper_rs, kinematic_end_position(case)),
        "paper_e_printed": float(printed[-1]),
        "diverged": rs.diverged,
    }


def round_floats(row: dict[str, Any], digits: int = 3) -> dict[str, Any]:
    """``row`` with its finite floats rounded to ``digits`` (the tables print to 0.01 mm and 0.01 %)."""
    return {k: (round(v, digits) if isinstance(v, float) and math.isfinite(v) else v) for k, v in row.items()}


def run_paper_experiment(
    progress: Progress | None = None,
    *,
    timestep: float | None = None,
    params: PaperModelParams | None = None,
    continuous: bool = True,
) -> dict[str, Any]:
    """Run Tables 5 and 6 (13 runs of 2 s) and compare with the kinematics and with the paper.

    Returns ``{"table5": [{"id", "RxS", "RyS", "RxK", "RyK", "e_percent", "paper_e_percent"}, ...],
    "table6": [{"mass_kg", ...same...}, ...], "summary": {...}}``, positions in mm. ``paper_e_percent`` is the
    paper's e recomputed from its printed RS and the exact RK (the printed e is ``paper_e_printed``).
    ``timestep`` overrides the model's step (the timestep study). With ``continuous``, Table 5's rows also hold
    the continuous-track model's end position and e on the same case (``RxC``, ``RyC``, ``continuous_e_percent``;
    docs/sim.md) and the summary its figures under ``"continuous"``.
    """
    import mujoco

    base = params or PaperModelParams()
    if timestep is not None:
        base = dataclasses.replace(base, timestep_s=float(timestep))
    tables = load_paper_tables()
    cases = paper_cases(tables)
    printed5 = {int(r[0]): r for r in tables["table5_simulation_vs_kinematics"]["rows"]}
    printed6 = {float(r[0]): r for r in tables["table6_mass_study"]["rows"]}
    total = len(cases) + len(MASSES_KG)
    say = progress or (lambda _msg: None)
    started = time.perf_counter()

    table5 = []
    for i, case in enumerate(cases, start=1):
        row = {"id": case.id, **_compare_run(case, base, printed5[case.id]), "roller_set": case.roller_set}
        table5.append(row)
        say(
            f"paper: run {i}/{total}: case {case.id} (delta {case.roller_set}, q_dot {case.qdot1:g}/"
            f"{case.qdot2:g} mm/s): e = {row['e_percent']:.2f} % (paper {row['paper_e_percent']:.2f} %)"
        )

    mass_case = cases[0]  # Table 6: delta 45/135, q_dot 100/-100 mm/s
    table6 = []
    for j, mass in enumerate(MASSES_KG, start=len(cases) + 1):
        params = dataclasses.replace(base, total_mass_kg=mass)
        row = {"mass_kg": mass, **_compare_run(mass_case, params, printed6[mass])}
        table6.append(row)
        say(
            f"paper: run {j}/{total}: mass {mass:g} kg: e = {row['e_percent']:.2f} % "
            f"(paper {row['paper_e_percent']:.2f} %)"
        )

    summary = _summary(table5, table6, base)
    if continuous:
        summary["continuous"] = _add_continuous_model(table5, cases)
        say(f"paper: continuous-track model on the 9 cases: {summary['continuous'].get('note', 'done')}")
    summary["wall_time_s"] = round(time.perf_counter() - started, 3)
    summary["mujoco_version"] = mujoco.__version__
    return {
        "table5": [round_floats(r) for r in table5],
        "table6": [round_floats(r) for r in table6],
        "summary": summary,
    }


def _add_continuous_model(table5: list[dict[str, Any]], cases: list[PaperCase]) -> dict[str, Any]:
    """Run the continuous-track model (:mod:`omnifuse.sim.continuous_cases`) on Table 5's cases; add its columns
    to ``table5``."""
    try:
        from omnifuse.sim.continuous_cases import continuous_paper_cases
    except ImportError as exc:
        return {"available": False, "note": f"the continuous-track model is not available ({exc})"}
    by_id = {int(r["id"]): r for r in continuous_paper_cases()}
    for row, case in zip(table5, cases, strict=True):
        c = by_id[case.id]
        row["RxC"], row["RyC"] = float(c["RxS"]), float(c["RyS"])
        row["continuous_e_percent"] = position_error_percent((row["RxC"], row["RyC"]), kinematic_end_position(case))
    e = [r["continuous_e_percent"] for r in table5]
    sets = list(dict.fromkeys(r["roller_set"] for r in table5))
    set_means = {s: _mean([r["continuous_e_percent"] for r in table5 if r["roller_set"] == s]) for s in sets}
    worst = max(table5, key=lambda r: r["continuous_e_percent"])
    return round_floats(
        {
            "available": True,
            "model": "continuous tracks (rollers with surface velocity), omnifuse.sim.continuous_cases",
            "mean_e_percent": _mean(e),
            "worst_e_percent": worst["continuous_e_percent"],
            "worst_id": worst["id"],
            "set_mean_e_percent": {k: round(v, 3) for k, v in set_means.items()},
            "worst_roller_set": max(set_means, key=set_means.__getitem__),
            "note": f"mean e {_mean(e):.2f} %, worst {worst['continuous_e_percent']:.2f} % in case {worst['id']}",
        }
    )


def _mean(values: Sequence[float]) -> float:
    return sum(values) / len(values)


def _summary(table5: list[dict[str, Any]], table6: list[dict[str, Any]], p: PaperModelParams) -> dict[str, Any]:
    ours = [r["e_percent"] for r in table5]
    paper = [r["paper_e_percent"] for r in table5]
    diverged = any(r["diverged"] for r in table5 + table6)
    sets = list(dict.fromkeys(r["roller_set"] for r in table5))

    def set_means(key: str) -> dict[str, float]:
        return {s: _mean([r[key] for r in table5 if r["roller_set"] == s]) for s in sets}

    ours_sets, paper_sets = set_means("e_percent"), set_means("paper_e_percent")
    worst = max(table5, key=lambda r: r["e_percent"] if math.isfinite(r["e_percent"]) else math.inf)
    paper_worst = max(table5, key=lambda r: r["paper_e_percent"])
    mass_e = [r["e_percent"] for r in table6]
    paper_mass_e = [r["paper_e_percent"] for r in table6]
    mean_e = _mean(ours)
    return round_floats(
        {
            "mean_e_percent": mean_e,
            "paper_mean_e_percent": _mean(paper),
            "worst_e_percent": worst["e_percent"],
            "worst_id": worst["id"],
            "paper_worst_e_percent": paper_worst["paper_e_percent"],
            "paper_worst_id": paper_worst["id"],
            "set_mean_e_percent": {k: round(v, 3) for k, v in ours_sets.items()},
            "paper_set_mean_e_percent": {k: round(v, 3) for k, v in paper_sets.items()},
            "worst_roller_set": max(ours_sets, key=lambda s: ours_sets[s] if math.isfinite(ours_sets[s]) else 1e9),
            "paper_worst_roller_set": max(paper_sets, key=paper_sets.__getitem__),
            "mass_spread_percent_points": max(mass_e) - min(mass_e),
            "paper_mass_spread_percent_points": max(paper_mass_e) - min(paper_mass_e),
            "diverged": diverged,
            "settings": _settings(p),
        }
    )


def _settings(p: PaperModelParams) -> dict[str, Any]:
    return {
        "timestep_s": p.timestep_s,
        "settle_s": SETTLE_S,
        "motion_s": MOTION_S,
        "cone": p.cone,
        "impratio": p.impratio,
        "solref": list(p.solref),
        "solimp": list(p.solimp),
        "friction": p.friction,
        "integrator": p.integrator,
        "drive": p.drive,
        "speed_ramp_s": p.speed_ramp_s,
        "drive_timeconst_s": p.drive_timeconst_s if p.drive == "equality" else None,
        "slide_kp_N_per_m": p.slide_kp,
        "slide_kv_Ns_per_m": p.slide_kv,
        "total_mass_kg": p.total_mass_kg,
        "body_mass_kg": p.body_mass_kg,
        "roller": {
            "shape": "capsule",
            "radius_m": p.roller_radius_m,
            "half_length_m": p.roller_half_length_m,
            "spacing_m": p.roller_spacing_m,
            "per_track": 2,
        },
        "track_x_m": list(p.track_x_m),
    }
