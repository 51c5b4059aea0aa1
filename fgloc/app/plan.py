"""``fgloc plan``: before the flight, what the batch will know (docs/planning.md).

A plan has no data. It simulates the planned flight (the scenario's path, sensors, wind and
priors, at one seed) and evaluates the batch graph's Fisher information at the simulated truth:
the Cramer-Rao one-sigmas of the bird's position over the flight, of the rope length, dt and the
camera time offset had the flight ended at each time, the weakest parameter directions with
names, the information of sliding windows (numerical rank and condition) and the excitation (the
rope's direction spread seen from the camera). The sensor noise of that one draw only sets the
fixes' covariances and the self-calibrated edge noise, which barely change between seeds; the
geometry (path, swing) is the plan's. A flight directory already flown is planned the same way,
at its truth when it has one, else at the batch's estimate.

A calibration manoeuvre (:class:`fgloc.sim.paths.Manoeuvre`) can be prepended, given or sized by
:func:`size_manoeuvre` to reach a target sigma of l and dt within a maximum swing angle.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from fgloc.base.errors import FglocError, SimulationError
from fgloc.base.flight import Flight
from fgloc.estimation.smoothing import SmootherOptions
from fgloc.estimation.smoothing.api import cramer_rao_information
from fgloc.estimation.smoothing.observability import (
    Direction,
    Information,
    WindowInformation,
    forward_parameter_covariances,
    rope_direction_spread,
    window_information,
)
from fgloc.sim.paths import Manoeuvre, ManoeuvreKind
from fgloc.sim.scenarios import Scenario, load_scenario

GRAVITY = 9.80665
#: The sigma columns of plan.csv besides t: the bird's position (the batch bound of the whole
#: planned flight at t) and the parameters (the bound of the flight flown up to t).
POSITION_COLUMNS = ("sigma_east", "sigma_north", "sigma_up")
PARAMETER_COLUMNS = ("sigma_rope_length", "sigma_dt_x", "sigma_dt_y", "sigma_dt_z", "sigma_time_offset")
_PARAMETER_INDEX = {"sigma_rope_length": "l", "sigma_dt_x": "dt_x", "sigma_dt_y": "dt_y", "sigma_dt_z": "dt_z", "sigma_time_offset": "t_F"}


@dataclass(frozen=True)
class PlanOptions:
    """``duration`` (s) of the survey (None: the scenario's), ``seed`` (None: the scenario's),
    ``manoeuvre`` flown before it, ``step`` (s) between plan.csv rows, ``window`` (s) of the
    observability windows, ``keyframe_stride`` of the plan's graph (every n-th camera frame a
    keyframe, the fixes in between carried to it: 1 is the batch's own graph; measured in
    benchmarks/bench_planning.py), ``smoother`` the batch's options (priors, noise)."""

    duration: float | None = None
    seed: int | None = None
    manoeuvre: Manoeuvre = Manoeuvre()
    step: float = 1.0
    window: float = 10.0
    keyframe_stride: int = 1
    smoother: SmootherOptions = SmootherOptions()


@dataclass
class Plan:
    """A plan: ``table`` (plan.csv), ``information`` (the whole flight's), ``directions`` (weakest
    first), ``windows``, the excitation ``spread_deg`` (after the manoeuvre: ``spread_survey_deg``),
    ``max_swing_deg`` (rope from vertical), the ``manoeuvre`` and when it ends (s), the
    ``rope_floor`` (m, :meth:`Information.rope_length_floor`), CPU seconds."""

    scenario: str
    seed: int
    duration: float
    table: pd.DataFrame
    information: Information
    directions: list[Direction]
    windows: list[WindowInformation]
    spread_deg: float
    spread_survey_deg: float | None
    max_swing_deg: float
    manoeuvre: Manoeuvre
    manoeuvre_end: float
    rope_floor: float = float("nan")
    cpu: dict[str, float] = field(default_factory=dict)

    def final(self) -> dict[str, float]:
        """The last row's sigmas (m, s) and the position sigmas' root mean square over the flight."""
        last = self.table.iloc[-1]
        out = {name: float(last[name]) for name in PARAMETER_COLUMNS}
        for name in POSITION_COLUMNS:
            out[f"rms_{name}"] = float(np.sqrt(np.nanmean(self.table[name] ** 2)))
        return out


def pendulum_period(rope_length: float) -> float:
    """Small-swing period (s) of the bird on its rope."""
    return 2.0 * math.pi * math.sqrt(rope_length / GRAVITY)


def tuned_manoeuvre(kind: ManoeuvreKind, speed: float, repeats: int, rope_length: float, angle_deg: float = 60.0) -> Manoeuvre:
    """A manoeuvre whose turn reversals come once per pendulum period (a zig-zag cycle, or one
    circle of the figure eight, lasts one period): each reversal then adds to the swing, so a few
    cycles at a moderate bank excite the rope's direction in the camera frame. ``speed`` sets the
    bank and so the swing."""
    period = pendulum_period(rope_length)
    if kind is ManoeuvreKind.FIGURE_EIGHT:
        radius = speed * period / (2.0 * math.pi)
    else:
        radius = speed * period / (4.0 * math.radians(angle_deg))
    return Manoeuvre(kind=kind, radius=radius, angle_deg=angle_deg, speed=speed, repeats=repeats)


def wobble_manoeuvre(bank_deg: float, period: float, repeats: int) -> Manoeuvre:
    """A wobble (:class:`fgloc.sim.paths.Manoeuvre`) of ``repeats`` circles in ``period`` s each whose
    radius tilts the UAV by ``bank_deg`` at full amplitude: ``radius = g tan(bank) / w^2``. A
    period well under the pendulum's (:func:`pendulum_period`) keeps the bird nearly still."""
    omega = 2.0 * math.pi / period
    radius = GRAVITY * math.tan(math.radians(bank_deg)) / omega**2
    return Manoeuvre(kind=ManoeuvreKind.WOBBLE, radius=radius, period=period, repeats=repeats)


def with_manoeuvre(scenario: Scenario, manoeuvre: Manoeuvre, duration: float) -> tuple[Scenario, float]:
    """The scenario flying ``manoeuvre`` first and then ``duration`` s of its path, and the time (s)
    the manoeuvre ends (its hover, acceleration and legs)."""
    extra = manoeuvre.nominal_duration()
    end = scenario.path.hover + extra if extra > 0 else 0.0
    path = replace(scenario.path, manoeuvre=manoeuvre)
    return replace(scenario, path=path, duration=float(duration + end)), end


def _simulate(scenario: Scenario, seed: int):
    from fgloc.sim import simulate

    return simulate(scenario, seed=seed)


def plan_flight(flight: Flight, options: PlanOptions, at=None, name: str = "flight", seed: int = 0,
                manoeuvre: Manoeuvre = Manoeuvre(), manoeuvre_end: float = 0.0, cpu: dict | None = None) -> Plan:
    """The plan of one flight (simulated or flown): the information at ``at`` (default the truth)."""
    cpu = dict(cpu or {})
    start = time.process_time()
    smoother = replace(options.smoother, keyframe_stride=options.keyframe_stride)
    information, graph, values = cramer_rao_information(flight, smoother, at)
    cpu["bound_s"] = time.process_time() - start
    start = time.process_time()
    t0, t1 = flight.start, flight.end
    times = np.arange(t0 + options.step, t1 + 1e-9, options.step)
    if len(times) == 0 or times[-1] < t1 - 1e-6:
        times = np.append(times, t1)
    forward = forward_parameter_covariances(graph, values, times)
    windows = window_information(graph, values, options.window) if t1 - t0 >= options.window else []
    cpu["information_s"] = time.process_time() - start
    bound = information.bound
    names = information.names
    table = {"t": times}
    for column, axis in zip(POSITION_COLUMNS, ("east", "north", "up")):
        table[column] = np.interp(times, bound.t, bound.std[axis])
    for column in PARAMETER_COLUMNS:
        i = names.index(_PARAMETER_INDEX[column])
        table[column] = np.sqrt(np.clip(forward[:, i, i], 0.0, None))
    reference = flight.truth if at is None else at
    swing = _swing_deg(flight, reference)
    spread = rope_direction_spread(flight, reference)
    survey_spread = rope_direction_spread(flight, reference, t_start=manoeuvre_end) if manoeuvre_end > 0 else None
    return Plan(name, seed, float(t1 - t0), pd.DataFrame(table), information, information.weakest_directions(3), windows,
                spread, survey_spread, swing, manoeuvre, manoeuvre_end, information.rope_length_floor(), cpu)


def _swing_deg(flight: Flight, trajectory) -> float:
    from fgloc.estimation.measurements import attach_point

    t = trajectory.t[(trajectory.t >= flight.master.t[0]) & (trajectory.t <= flight.master.t[-1])]
    R_GB, p_B = flight.master.interpolate(t)
    rope = trajectory.at(t).position - attach_point(flight.config, R_GB, p_B)
    cos = -rope[:, 2] / np.linalg.norm(rope, axis=1)
    return float(np.degrees(np.max(np.arccos(np.clip(cos, -1.0, 1.0)))))


def plan_scenario(scenario: Scenario | str, options: PlanOptions = PlanOptions()) -> Plan:
    """Simulate the planned flight (``options.manoeuvre``, else the scenario's own, flown first;
    ``options.duration`` s of the path after it) and plan it."""
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    duration = scenario.duration if options.duration is None else float(options.duration)
    # The options' manoeuvre, else the scenario's own (a YAML scenario may carry one).
    manoeuvre = options.manoeuvre if options.manoeuvre.active else scenario.path.manoeuvre
    planned, end = with_manoeuvre(scenario, manoeuvre, duration)
    seed = int(scenario.seed if options.seed is None else options.seed)
    start = time.process_time()
    simulation = _simulate(planned, seed)
    cpu = {"simulate_s": time.process_time() - start}
    return plan_flight(simulation.flight, options, name=scenario.name, seed=seed, manoeuvre=manoeuvre,
                       manoeuvre_end=end, cpu=cpu)


def plan_directory(directory: Path | str, options: PlanOptions = PlanOptions()) -> Plan:
    """Plan a flight directory already flown: at its truth when it has one, else at the batch's
    estimate (the information the batch had on that flight)."""
    from fgloc.base.flight import load_flight
    from fgloc.estimation.smoothing import run_smoother

    flight = load_flight(directory)
    at = None
    cpu = {}
    if flight.truth is None:
        start = time.process_time()
        at = run_smoother(flight, options=replace(options.smoother, marginals=False)).trajectory
        cpu["estimate_s"] = time.process_time() - start
    return plan_flight(flight, options, at=at, name=Path(directory).name, seed=int(flight.config.metadata.get("seed") or 0), cpu=cpu)


@dataclass(frozen=True)
class ManoeuvreTrial:
    """One candidate of :func:`size_manoeuvre`: the manoeuvre, its extra flight time (s), the sigmas
    (m) of l and the worst dt axis at the end of the trial flight, its maximum swing (deg), whether
    it met the target and the rope-length floor (m) no manoeuvre can beat."""

    manoeuvre: Manoeuvre
    extra_s: float
    sigma_rope_length: float
    sigma_dt: float
    max_swing_deg: float
    met: bool
    rope_floor: float = float("nan")


def _candidates(kind: ManoeuvreKind, repeats: int, rope_length: float, speeds: tuple[float, ...], banks: tuple[float, ...],
                period: float, wobble_step: int) -> list[Manoeuvre]:
    """The trial manoeuvres of one size, gentlest first: pendulum-tuned turns at each speed, or a
    wobble of ``repeats * wobble_step`` circles at each bank."""
    if kind is ManoeuvreKind.WOBBLE:
        return [wobble_manoeuvre(bank, period, repeats * wobble_step) for bank in sorted(banks)]
    return [tuned_manoeuvre(kind, speed, repeats, rope_length) for speed in sorted(speeds)]


def size_manoeuvre(scenario: Scenario | str, kind: ManoeuvreKind = ManoeuvreKind.ZIGZAG, target_sigma: float = 0.005,
                   max_swing_deg: float = 30.0, max_extra_s: float = 60.0, tail: float = 10.0,
                   speeds: tuple[float, ...] = (3.0, 4.0, 5.0), seed: int | None = None,
                   options: PlanOptions = PlanOptions(), banks: tuple[float, ...] = (8.0, 12.0, 16.0),
                   period: float = 2.0, wobble_step: int = 5) -> tuple[Manoeuvre | None, list[ManoeuvreTrial]]:
    """The shortest manoeuvre of ``kind`` whose trial flight (the manoeuvre and ``tail`` s of the
    path) gets the sigmas of l and of every dt axis to ``target_sigma`` (m) within ``max_swing_deg``
    of rope swing from the vertical and ``max_extra_s`` of extra flight. Zig-zag and figure eight:
    pendulum-tuned (:func:`tuned_manoeuvre`), repeats 1, 2, ... and for each the ``speeds`` from
    gentle to brisk; wobble (:func:`wobble_manoeuvre`): ``wobble_step``, 2 ``wobble_step``, ...
    circles of ``period`` s at each of the ``banks`` (deg). A harder one swings more: once one
    exceeds the swing limit, harder ones of that size are not tried, and once the gentlest does, no
    larger size is. The search also stops when the target lies below the rope-length floor
    (:meth:`Information.rope_length_floor`), which no manoeuvre beats. Returns the manoeuvre (None
    when none qualifies) and every trial."""
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if target_sigma <= 0 or max_swing_deg <= 0 or max_extra_s <= 0:
        raise FglocError("size_manoeuvre needs a positive target sigma, swing limit and extra time")
    trials: list[ManoeuvreTrial] = []
    seed = int(scenario.seed if seed is None else seed)
    repeats = 1
    while True:
        tried = False
        for manoeuvre in _candidates(kind, repeats, scenario.rope_length, speeds, banks, period, wobble_step):
            if manoeuvre.nominal_duration() > max_extra_s:
                continue
            tried = True
            plan = plan_scenario(scenario, replace(options, duration=tail, seed=seed, manoeuvre=manoeuvre))
            final = plan.final()
            sigma_dt = max(final["sigma_dt_x"], final["sigma_dt_y"], final["sigma_dt_z"])
            met = (final["sigma_rope_length"] <= target_sigma and sigma_dt <= target_sigma and plan.max_swing_deg <= max_swing_deg)
            trials.append(ManoeuvreTrial(manoeuvre, manoeuvre.nominal_duration(), final["sigma_rope_length"], sigma_dt,
                                         plan.max_swing_deg, met, plan.rope_floor))
            if met:
                return manoeuvre, trials
            if plan.rope_floor > target_sigma:  # no manoeuvre gets l there: the markers' z priors limit it
                return None, trials
            if plan.max_swing_deg > max_swing_deg:
                break
        if not tried or trials[-1].manoeuvre == _candidates(kind, repeats, scenario.rope_length, speeds, banks, period,
                                                            wobble_step)[0] and trials[-1].max_swing_deg > max_swing_deg:
            # Even the gentlest one swings too far: a manoeuvre's swing grows with its size.
            return None, trials
        repeats += 1


# --------------------------------------------------------------------------------------------
# Output


def _direction_dict(d: Direction) -> dict:
    return {"label": d.label, "sigma_m": d.sigma, "prior_sigma_m": d.prior_sigma, "ratio": d.ratio}


def _window_dict(w: WindowInformation) -> dict:
    return {"t_start": w.t_start, "t_end": w.t_end, "rank": w.rank, "determined": w.determined, "condition": w.condition,
            "weakest": w.weakest, "eigenvalues": [float(x) for x in w.eigenvalues]}


def plan_summary(plan: Plan) -> dict:
    """The plan as plain data (plan.json)."""
    manoeuvre = {k: (v.value if hasattr(v, "value") else v) for k, v in asdict(plan.manoeuvre).items()}
    return {
        "scenario": plan.scenario, "seed": plan.seed, "duration_s": plan.duration,
        "manoeuvre": manoeuvre, "manoeuvre_end_s": plan.manoeuvre_end, "manoeuvre_extra_s": plan.manoeuvre.nominal_duration(),
        "manoeuvre_bank_deg": plan.manoeuvre.bank_deg() if plan.manoeuvre.kind is not ManoeuvreKind.NONE else 0.0,
        "final": plan.final(), "weakest_directions": [_direction_dict(d) for d in plan.directions],
        "parameters": {"names": list(plan.information.names),
                       "sigma": [float(s) for s in np.sqrt(np.diag(plan.information.covariance))],
                       "prior_sigma": [float(s) for s in plan.information.prior]},
        "windows": [_window_dict(w) for w in plan.windows],
        "rope_direction_spread_deg": plan.spread_deg, "rope_direction_spread_survey_deg": plan.spread_survey_deg,
        "max_swing_deg": plan.max_swing_deg, "rope_length_floor_m": plan.rope_floor, "cpu_s": plan.cpu,
    }


def plan_markdown(plan: Plan) -> str:
    """plan.md: the figures a surveyor reads before the flight."""
    final = plan.final()
    cm = 100.0
    lines = [f"# Plan: {plan.scenario} (seed {plan.seed}, {plan.duration:.0f} s)", ""]
    if plan.manoeuvre.kind is not ManoeuvreKind.NONE:
        m = plan.manoeuvre
        how = (f"{m.repeats} circles of {m.radius:.2f} m radius in {m.period:.1f} s each, heading held" if m.kind is ManoeuvreKind.WOBBLE
               else f"{m.repeats} x, radius {m.radius:.1f} m, {m.speed:.1f} m/s")
        lines += [f"Calibration manoeuvre: {m.kind.value}, {how} (bank {m.bank_deg():.0f} deg), ends at {plan.manoeuvre_end:.1f} s "
                  f"({m.nominal_duration():.1f} s of extra flight).", ""]
    lines += ["Predicted one-sigma of the batch at the end of the flight:", "",
              "| rope length | dt_x | dt_y | dt_z | time offset |", "|---|---|---|---|---|",
              f"| {final['sigma_rope_length'] * cm:.2f} cm | {final['sigma_dt_x'] * cm:.2f} cm | {final['sigma_dt_y'] * cm:.2f} cm "
              f"| {final['sigma_dt_z'] * cm:.2f} cm | {final['sigma_time_offset'] * 1e3:.2f} ms |", "",
              f"Bird position, root mean square of the one-sigma over the flight: east {final['rms_sigma_east'] * cm:.2f} cm, "
              f"north {final['rms_sigma_north'] * cm:.2f} cm, up {final['rms_sigma_up'] * cm:.2f} cm.", "",
              f"Rope-length floor: no manoeuvre gets l below {plan.rope_floor * cm:.2f} cm with these priors (the bird hangs "
              "along its rope, so l and the markers' z are one direction for vision; measure the marker centres better "
              "to lower it).", "",
              "Weakest directions of the parameters (sigma along them against the prior's; a ratio near 1: the flight does not "
              "determine it):", "", "| direction | sigma | prior | ratio |", "|---|---|---|---|"]
    for d in plan.directions:
        lines.append(f"| {d.label} | {d.sigma * cm:.2f} cm | {d.prior_sigma * cm:.2f} cm | {d.ratio:.2f} |")
    survey = "" if plan.spread_survey_deg is None else f" ({plan.spread_survey_deg:.1f} deg after the manoeuvre)"
    lines += ["", f"Excitation: rope-direction spread in the camera frame {plan.spread_deg:.1f} deg{survey}; "
              f"maximum swing from the vertical {plan.max_swing_deg:.1f} deg.", ""]
    if plan.windows:
        lines += [f"Observability of {plan.windows[0].t_end - plan.windows[0].t_start:.0f} s windows (the window's "
                  "measurements alone, information scaled by the prior; numerical rank of "
                  f"{len(plan.windows[0].eigenvalues)} parameters, directions known better than the prior, condition):", "",
                  "| window (s) | rank | determined | condition | weakest |", "|---|---|---|---|---|"]
        for w in plan.windows:
            lines.append(f"| {w.t_start:.1f}-{w.t_end:.1f} | {w.rank} | {w.determined} | {w.condition:.2e} | {w.weakest} |")
    return "\n".join(lines) + "\n"


def plot_plan(plan: Plan, path: Path) -> None:
    """plan.png: the position and parameter sigmas over time, and the windows' eigenvalues."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = plan.table
    fig, axes = plt.subplots(1, 3 if plan.windows else 2, figsize=(15 if plan.windows else 10, 4))
    for column in POSITION_COLUMNS:
        axes[0].plot(table.t, 100 * table[column], label=column.removeprefix("sigma_"))
    axes[0].set_ylabel("bird position one-sigma (cm)")
    axes[0].set_title("position (batch of the whole flight)")
    for column in PARAMETER_COLUMNS[:-1]:
        axes[1].plot(table.t, 100 * table[column], label=column.removeprefix("sigma_"))
    axes[1].set_ylabel("one-sigma (cm)")
    axes[1].set_title("parameters, had the flight ended at t")
    for ax in axes[:2]:
        ax.set_xlabel("t (s)")
        ax.legend(fontsize=8)
        if plan.manoeuvre_end > 0:
            ax.axvline(plan.manoeuvre_end, color="grey", ls="--", lw=0.8)
    if plan.windows:
        mid = [0.5 * (w.t_start + w.t_end) for w in plan.windows]
        eig = np.array([w.eigenvalues for w in plan.windows])
        for j in range(eig.shape[1]):
            axes[2].semilogy(mid, np.clip(eig[:, j], 1e-12, None), lw=0.8, marker="o", ms=3)
        axes[2].axhline(1.0, color="k", ls=":", lw=0.8)
        axes[2].set_xlabel("window centre (s)")
        axes[2].set_ylabel("scaled information eigenvalue")
        axes[2].set_title("windows: (prior sigma / window sigma)^2")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_plan(plan: Plan, out: Path | str, force: bool = False, trials: list[ManoeuvreTrial] | None = None,
               inputs: tuple[Path | str, ...] = ()) -> Path:
    """Write OUT/plan.csv, windows.csv, plan.json, plan.md and plan.png, atomically (the whole
    folder appears at once)."""
    from fgloc.app.outputs import check_output
    from fgloc.base.atomic import OutputKind, atomic_directory

    out = check_output(out, OutputKind.PLAN, inputs, force)
    summary = plan_summary(plan)
    if trials is not None:
        summary["manoeuvre_trials"] = [{"kind": t.manoeuvre.kind.value, "repeats": t.manoeuvre.repeats, "speed": t.manoeuvre.speed,
                                        "radius": t.manoeuvre.radius, "period": t.manoeuvre.period,
                                        "bank_deg": t.manoeuvre.bank_deg(), "extra_s": t.extra_s, "rope_floor": t.rope_floor, "sigma_rope_length": t.sigma_rope_length, "sigma_dt": t.sigma_dt,
                                        "max_swing_deg": t.max_swing_deg, "met": t.met} for t in trials]
    with atomic_directory(out, OutputKind.PLAN, force=force) as temporary:
        plan.table.to_csv(temporary / "plan.csv", index=False, float_format="%.6g")
        pd.DataFrame([{k: v for k, v in _window_dict(w).items() if k != "eigenvalues"} for w in plan.windows]
                     ).to_csv(temporary / "windows.csv", index=False, float_format="%.6g")
        (temporary / "plan.json").write_text(json.dumps(summary, indent=2) + "\n")
        (temporary / "plan.md").write_text(plan_markdown(plan))
        plot_plan(plan, temporary / "plan.png")
    return out


def is_flight_directory(value: str) -> bool:
    """A directory holding flight.yaml is planned as a flight flown; anything else is a scenario."""
    return Path(value).is_dir() and (Path(value) / "flight.yaml").is_file()


__all__ = ["Plan", "PlanOptions", "ManoeuvreTrial", "SimulationError", "plan_directory", "plan_flight", "plan_scenario",
           "size_manoeuvre", "tuned_manoeuvre", "wobble_manoeuvre", "with_manoeuvre", "write_plan"]
