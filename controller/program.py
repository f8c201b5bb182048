"""Motion programs: an ordered list of steps, validated whole before anything moves, run step
by step (`motion run FILE`, the service's ``run``).

A step is a move (``move = {x = 10}``: absolute, or ``relative = true``; several axes are a
straight coordinated segment), a velocity move for a time or a distance (``velocity =
{x = 20}`` with ``for_s`` or ``distance``), a dwell (``dwell_s``) or a homing (``home =
["x"]`` or ``"all"``, ``method``), each with optional lower limits (``vmax``, ``amax``,
``dmax``, ``jmax``). How a move joins the step before
it is its ``buffer`` mode, as PLCopen names them:

- ``buffered`` (the default): it starts once the step before has arrived, at rest;
- ``aborting``: it starts ``after_s`` seconds (0 by default) after the step before started,
  and replaces it, replanned from wherever the axis is then;
- ``blend_low``, ``blend_high``, ``blend_previous``, ``blend_next``: the axis passes the step
  before's target without stopping, at the lower or higher of the two steps' velocities, the
  previous step's, or this step's; never faster than either step's limits allow, nor so
  fast that this step could not stop at its own target in time, and at rest where the
  direction reverses. Every segment is time-optimal for its boundary states.

A coordinated (multi-axis) step blends the corner at the step before's target with
``blend_tolerance = P``: the path passes the corner at most P (user units) from it, straight
outside the blend (``blend.py``, as LinuxCNC's G64 P); the step before must move the same
axes. The PLCopen modes name a join velocity, which a corner does not have: on a coordinated
step they are refused, pointing to blend_tolerance.

Moves that blend are planned as one chain (``chain``, ``path``) and run as one command;
everything else runs as commands of its own, each waiting for the one before.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from controller import blend, plans
from controller.config import AxisConfig, Config
from controller.errors import InputError
from controller.trajectory import (
    LIMIT_NAMES,
    Limits,
    PlanningError,
    State,
    Trajectory,
    plan_move,
    plan_velocity,
)
from controller.validate import ConfigError, finite

BUFFER_MODES = ("buffered", "aborting", "blend_low", "blend_high", "blend_previous",
                "blend_next")  # fmt: skip
BLENDS = BUFFER_MODES[2:]
MAX_STEPS = 10_000
MAX_REPEAT = 1_000_000
STEP_KEYS = {"move", "relative", "velocity", "for_s", "dwell_s", "home", "method", "buffer",
             "after_s", "name", "blend_tolerance", "distance", *LIMIT_NAMES}  # fmt: skip
# A blend velocity is searched down to where both segments plan, in this many halvings.
_BLEND_BISECTIONS = 12


@dataclass(frozen=True)
class Step:
    index: int  # 1-based, as messages name it
    kind: str  # "move", "velocity", "dwell", "home"
    targets: dict[str, float] = field(default_factory=dict)  # move: axis -> target / velocity
    relative: bool = False
    for_s: float = 0.0
    dwell_s: float = 0.0
    axes: tuple[str, ...] = ()  # home: which
    method: int | None = None
    buffer: str = "buffered"
    after_s: float = 0.0
    limits: dict[str, float] = field(default_factory=dict)  # per-step lower limits
    name: str = ""
    blend_tolerance: float = 0.0  # a coordinated step: how far from the corner it may pass

    def describe(self) -> str:
        label = f" ({self.name})" if self.name else ""
        return f"step {self.index}{label}"


@dataclass(frozen=True)
class Program:
    steps: tuple[Step, ...]
    repeat: int = 1


def parse(raw: Any, cfg: Config) -> Program:
    """A program from its TOML or JSON document; InputError naming the step and the field."""
    if not isinstance(raw, dict):
        raise InputError(f"a program is a table with [[step]] entries, got {type(raw).__name__}")
    unknown = sorted(set(raw) - {"step", "repeat"})
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in the program (known: repeat, step)")
    steps_raw = raw.get("step")
    if not isinstance(steps_raw, list) or not steps_raw:
        raise InputError("a program needs one or more [[step]] tables")
    if len(steps_raw) > MAX_STEPS:
        raise InputError(f"a program has at most {MAX_STEPS} steps, got {len(steps_raw)}")
    repeat = raw.get("repeat", 1)
    if isinstance(repeat, bool) or not isinstance(repeat, int) or not 1 <= repeat <= MAX_REPEAT:
        raise InputError(f"repeat must be an integer in 1..{MAX_REPEAT}, got {repeat!r}")
    steps: list[Step] = []
    for i, raw_step in enumerate(steps_raw):
        steps.append(_step(i + 1, raw_step, cfg, steps[-1] if steps else None))
    return Program(tuple(steps), repeat)


@contextlib.contextmanager
def _named(where: str) -> Iterator[None]:
    """A refusal of one step's value names the step."""
    try:
        yield
    except (InputError, PlanningError) as err:
        raise InputError(f"{where}: {err}") from None


def _number(where: str, key: str, value: Any, positive: bool = False) -> float:
    got = finite(value)
    if got is None or (positive and got <= 0.0):
        want = "a positive number" if positive else "a finite number"
        raise InputError(f"{where}: {key} must be {want}, got {value!r}")
    return got


def _step(index: int, raw: Any, cfg: Config, before: Step | None) -> Step:
    where = f"step {index}"
    if not isinstance(raw, dict):
        raise InputError(f"{where} must be a table, got {raw!r}")
    unknown = sorted(set(raw) - STEP_KEYS)
    if unknown:
        raise InputError(
            f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(STEP_KEYS))})"
        )
    kinds = [k for k in ("move", "velocity", "dwell_s", "home") if k in raw]
    if len(kinds) != 1:
        raise InputError(f"{where}: give exactly one of move, velocity, dwell_s, home "
                         f"(got {', '.join(kinds) or 'none'})")  # fmt: skip
    name = raw.get("name", "")
    if not isinstance(name, str):
        raise InputError(f"{where}: name must be a string, got {name!r}")
    buffer = raw.get("buffer", "buffered")
    if buffer not in BUFFER_MODES:
        raise InputError(f"{where}: buffer must be one of {', '.join(BUFFER_MODES)}, got "
                         f"{buffer!r}")  # fmt: skip
    limits = {n: _number(where, n, raw[n], positive=True) for n in LIMIT_NAMES if n in raw}
    common: dict[str, Any] = {"index": index, "buffer": buffer, "limits": limits, "name": name}
    if "after_s" in raw:
        if buffer != "aborting":
            raise InputError(f'{where}: after_s is for buffer = "aborting"')
        common["after_s"] = _number(where, "after_s", raw["after_s"])
        if common["after_s"] < 0:
            raise InputError(f"{where}: after_s must be >= 0, got {raw['after_s']!r}")
    kind = kinds[0]
    if kind in ("move", "velocity"):
        table = raw[kind]
        if not isinstance(table, dict) or not table:
            raise InputError(f"{where}: {kind} must be a table of axis = value, got {table!r}")
        targets = {}
        for axis, value in table.items():
            try:
                cfg.axis(axis)
            except ConfigError as err:
                raise InputError(f"{where}: {kind}: {err}") from None
            targets[axis] = _number(where, f"{kind}.{axis}", value)
        if kind == "velocity":
            if ("for_s" in raw) == ("distance" in raw):
                raise InputError(f"{where}: a velocity step needs for_s (how long, seconds) "
                                 "or distance (how far), one of them")  # fmt: skip
            if len(targets) != 1 or buffer in BLENDS:
                raise InputError(f"{where}: a velocity step moves one axis, buffered or aborting")
            ((axis, v),) = targets.items()
            if "distance" in raw:  # a relative move at that velocity at most
                distance = _number(where, "distance", raw["distance"], positive=True)
                if v == 0.0:
                    raise InputError(f"{where}: a velocity step for a distance needs a "
                                     "velocity other than 0")  # fmt: skip
                common["limits"] = {**limits, "vmax": min(abs(v), limits.get("vmax", abs(v)))}
                with _named(where):
                    plans.check_distance(cfg.axis(axis), distance)
                    cfg.axis(axis).capped_limits(**common["limits"])
                return Step(kind="move", targets={axis: math.copysign(distance, v)},
                            relative=True, **common)  # fmt: skip
            with _named(where):
                plans.check_jog(cfg.axis(axis), v, cfg.axis(axis).capped_limits(**limits))
            return Step(
                kind="velocity",
                targets=targets,
                for_s=_number(where, "for_s", raw["for_s"], positive=True),
                **common,
            )
        for key in ("for_s", "distance"):
            if key in raw:
                raise InputError(f"{where}: {key} is for a velocity step, not a move")
        relative = raw.get("relative", False)
        if not isinstance(relative, bool):
            raise InputError(f"{where}: relative must be true or false, got {relative!r}")
        for axis, target in targets.items():
            a = cfg.axis(axis)
            with _named(where):
                (plans.check_distance if relative else plans.check_target)(a, target)
                a.capped_limits(**limits)  # lower only: refused here if higher
        if buffer in BLENDS and len(targets) > 1:
            raise InputError(f"{where}: {buffer} names a join velocity, which a coordinated "
                             "corner does not have: blend it with blend_tolerance = how far "
                             f"from the corner ({cfg.axis(next(iter(targets))).unit}) the path "
                             "may pass")  # fmt: skip
        if "blend_tolerance" in raw:
            tolerance = _number(where, "blend_tolerance", raw["blend_tolerance"])
            if tolerance < 0.0:
                raise InputError(f"{where}: blend_tolerance must be >= 0, got {tolerance!r}")
            if len(targets) < 2:
                raise InputError(f"{where}: blend_tolerance is for a coordinated step; one "
                                 "axis blends with buffer = blend_low (or _high, _previous, "
                                 "_next)")  # fmt: skip
            same = (
                before is not None and before.kind == "move" and set(before.targets) == set(targets)
            )
            if not same or buffer != "buffered":
                raise InputError(f"{where}: blend_tolerance blends the corner with the step "
                                 f"before, which must be a move of the same axes "
                                 f"({', '.join(targets)}), and takes no buffer mode")  # fmt: skip
            common["blend_tolerance"] = tolerance
        return Step(kind="move", targets=targets, relative=relative, **common)
    for key in ("relative", "for_s", "distance", "blend_tolerance", *LIMIT_NAMES):
        if key in raw:
            raise InputError(f"{where}: {key} is not for a {kind.removesuffix('_s')} step")
    if buffer != "buffered":
        raise InputError(f"{where}: a {kind.removesuffix('_s')} step is buffered (it waits "
                         "for the step before to arrive)")  # fmt: skip
    if kind == "dwell_s":
        return Step(kind="dwell", dwell_s=_number(where, "dwell_s", raw["dwell_s"]),
                    **common)  # fmt: skip
    home = raw["home"]
    axes = tuple(a.name for a in cfg.axes) if home == "all" else home
    if not isinstance(axes, list | tuple) or not axes:
        raise InputError(f'{where}: home must be a list of axes or "all", got {home!r}')
    for axis in axes:
        try:
            cfg.axis(axis)
        except (ConfigError, TypeError) as err:
            raise InputError(f"{where}: home: {err}") from None
    method = raw.get("method")
    if method is not None and (isinstance(method, bool) or not isinstance(method, int)):
        raise InputError(f"{where}: method must be an integer, got {method!r}")
    return Step(kind="home", axes=tuple(axes), method=method, **common)


# -- planning ----------------------------------------------------------------------------------


def runs(program: Program) -> list[list[Step]]:
    """The steps as they run: a move and the moves that blend into it are one run; every
    other step a run of its own."""
    out: list[list[Step]] = []
    for step in program.steps:
        blends_in = (step.kind == "move" and (step.buffer in BLENDS or step.blend_tolerance > 0)
                     and out and out[-1][-1].kind == "move"
                     and set(out[-1][-1].targets) == set(step.targets))  # fmt: skip
        if blends_in:
            out[-1].append(step)
        else:
            out.append([step])
    return out


def predict(program: Program, cfg: Config, start: dict[str, float]) -> list[float | None]:
    """Plan every run from where the axes stand (``start``: axis -> position), as they will
    run: InputError naming the step of the first that cannot (a target or a path beyond the
    soft limits, limits above the axis's, a blend that cannot be planned). Nothing moves.
    Returns each run's planned seconds (None for a homing: the drive's own)."""
    where = dict(start)
    planned: list[float | None] = []
    for run in runs(program):
        first = run[0]
        planned.append(first.dwell_s if first.kind == "dwell" else None)
        if first.kind == "move":
            missing = [a for a in first.targets if a not in where]
            if missing:
                raise InputError(f"{first.describe()}: the position of axis {missing[0]} is "
                                 "not known")  # fmt: skip
            if len(run) > 1 and len(first.targets) > 1:
                plan, planned_path = path(run, cfg, {a: State(where[a]) for a in first.targets})
                where.update(zip(plan.names, plan.waypoints[-1], strict=True))
                planned[-1] = planned_path.trajs[0].duration
            elif len(first.targets) > 1:
                ends = coordinated_targets(first, where)
                starts = [State(where[a]) for a in ends]
                cfgs = [cfg.axis(a) for a in ends]
                try:
                    planned[-1] = plans.sync(
                        starts,
                        list(ends.values()),
                        [c.capped_limits(**first.limits) for c in cfgs],
                        cfgs,
                        "phase",
                    )[0].duration
                except (PlanningError, InputError) as err:
                    raise InputError(f"{first.describe()}: {err}") from None
                where.update(ends)
            else:
                (axis,) = first.targets
                with _named(run[-1].describe() if len(run) > 1 else first.describe()):
                    traj, _ = chain(run, cfg.axis(axis), where[axis])
                where[axis] = traj.at(traj.duration)[0]
                planned[-1] = traj.duration
        elif first.kind == "velocity":
            ((axis, v),) = first.targets.items()
            a = cfg.axis(axis)
            lim = a.capped_limits(**first.limits)
            try:
                traj = timed_velocity(State(where.get(axis, 0.0)), v, first.for_s, lim, a)
            except (PlanningError, InputError) as err:
                raise InputError(f"{first.describe()}: {err}") from None
            where[axis] = traj.at(traj.duration)[0]
            planned[-1] = traj.duration
        elif first.kind == "home":
            for axis in first.axes:  # homed, an axis stands at its home offset
                where[axis] = cfg.axis(axis).homing.offset
    return planned


@dataclass(frozen=True)
class PathPlan:
    """A run of coordinated steps as ``blend.plan_path`` takes it."""

    names: list[str]
    waypoints: list[list[float]]  # per step, per axis (absolute)
    limits: list[list[Limits]]  # per step, per axis
    tolerances: list[float]  # per corner

    @staticmethod
    def of(run: list[Step], cfg: Config, where: dict[str, float]) -> PathPlan:
        names = list(run[0].targets)
        here = dict(where)
        waypoints, limits = [], []
        for step in run:
            here.update(coordinated_targets(step, here))
            waypoints.append([here[n] for n in names])
            limits.append([cfg.axis(n).capped_limits(**step.limits) for n in names])
        return PathPlan(names, waypoints, limits, [s.blend_tolerance for s in run[1:]])


def path(run: list[Step], cfg: Config, starts: dict[str, State]) -> tuple[PathPlan, blend.Path]:
    """A run of coordinated steps, their corners blended (``blend.py``), from ``starts``;
    InputError naming the last step if it cannot be planned."""
    plan = PathPlan.of(run, cfg, {n: s.p for n, s in starts.items()})
    with _named(run[-1].describe()):
        return plan, blend.plan_path([starts[n] for n in plan.names], plan.waypoints,
                                           plan.limits, [cfg.axis(n) for n in plan.names],
                                           plan.tolerances)  # fmt: skip


def is_replaced_next(program: Program, step: Step) -> bool:
    """Whether the step after ``step`` is ``aborting`` (it replaces ``step`` while it runs)."""
    after = [s for s in program.steps if s.index == step.index + 1]
    return bool(after) and after[0].buffer == "aborting"


def coordinated_targets(step: Step, where: dict[str, float]) -> dict[str, float]:
    return {a: (where[a] + t if step.relative else t) for a, t in step.targets.items()}


def timed_velocity(start: State, velocity: float, for_s: float, limits: Limits,
                   cfg: AxisConfig) -> Trajectory:  # fmt: skip
    """A velocity move for a time: up to ``velocity``, cruising until ``for_s``, then to rest;
    its whole path inside the soft limits (InputError)."""
    up = plan_velocity(start, velocity, limits)
    cruise_s = max(0.0, for_s - up.duration)
    p, v, a, _ = up.at(up.duration)
    cruise = Trajectory((p, v, a), [(cruise_s, 0.0)] if cruise_s > 0 else [])
    p, v, a, _ = cruise.at(cruise.duration)
    down = plan_velocity(State(p, v, a), 0.0, limits)
    traj = up.then(cruise).then(down)
    plans.check_path(traj, start, cfg, f"velocity move at {velocity:g} {cfg.unit}/s")
    return traj


@dataclass(frozen=True)
class Leg:
    """One move of a chain: its absolute target and limits, how it joins the leg before
    (its step's buffer mode) and what messages call it."""

    target: float
    limits: Limits
    buffer: str = "buffered"
    what: str = "the move"


def legs(run: list[Step], cfg: AxisConfig, start_p: float) -> list[Leg]:
    """A run's moves with their targets made absolute from ``start_p``."""
    out, p = [], start_p
    for step in run:
        (t,) = step.targets.values()
        p = p + t if step.relative else t
        out.append(Leg(p, cfg.capped_limits(**step.limits), step.buffer, step.describe()))
    return out


def chain(run: list[Step], cfg: AxisConfig, start_p: float) -> tuple[Trajectory, list[float]]:
    """One axis's moves that blend, planned as one trajectory from rest at ``start_p``: each
    segment to its target at the join velocity its successor's buffer mode asks (see the
    module), the last to rest. Returns it and the time each step's target is passed."""
    return plan_legs(legs(run, cfg, start_p), cfg, State(start_p))


def plan_legs(chain_legs: list[Leg], cfg: AxisConfig, start: State,
              k: float = 1.0) -> tuple[Trajectory, list[float]]:  # fmt: skip
    """``chain_legs`` from ``start`` (moving, after a feed override: braked into the new
    limits first at the axis's own) with every leg's limits scaled by the override ``k``
    (``plans.scaled``). Returns the trajectory and the time each leg's target is passed."""
    limits = [plans.scaled(leg.limits, k, cfg.limits) if k != 1.0 else leg.limits
              for leg in chain_legs]  # fmt: skip
    targets = [leg.target for leg in chain_legs]
    state = start
    traj: Trajectory | None = None
    passed = []
    for i, (leg, lim) in enumerate(zip(chain_legs, limits, strict=True)):
        last = i + 1 >= len(chain_legs)
        v_end = 0.0
        if not last:
            v_end = _join_velocity(chain_legs[i + 1].buffer, state.p, leg.target,
                                   targets[i + 1], lim, limits[i + 1])  # fmt: skip
        segment = _segment(leg.what, cfg, state, leg.target, lim, v_end,
                           None if last else (targets[i + 1], limits[i + 1]))  # fmt: skip
        traj = segment if traj is None else traj.then(segment)
        passed.append(traj.duration)
        _, v, a = segment.end
        state = State(leg.target, v, 0.0 if v == 0.0 else a)
    assert traj is not None
    plans.check_path(traj, start, cfg, "the move")
    return traj, passed


def _join_velocity(mode: str, start: float, here: float, then: float, lim: Limits,
                   next_lim: Limits) -> float:  # fmt: skip
    """The velocity at the join, signed, before feasibility (``_segment`` lowers it)."""
    into, out = here - start, then - here
    if into == 0.0 or out == 0.0 or (into > 0) != (out > 0):
        return 0.0  # it reverses (or stands): at rest
    v_prev, v_next = lim.vmax, next_lim.vmax
    speed = {"blend_low": min(v_prev, v_next), "blend_high": max(v_prev, v_next),
             "blend_previous": v_prev, "blend_next": v_next}[mode]  # fmt: skip
    speed = min(speed, lim.vmax, next_lim.vmax)  # never faster than either step allows
    return math.copysign(speed, into)


def _segment(what: str, cfg: AxisConfig, state: State, target: float, lim: Limits,
             v_end: float, successor: tuple[float, Limits] | None) -> Trajectory:  # fmt: skip
    """The segment to ``target`` arriving at ``v_end``, or as near it as plans: lowered by
    bisection until the segment plans and the successor can still stop at its target from
    the join (else a join at rest)."""

    def plan(v: float) -> Trajectory | None:
        try:
            traj = plans.within(
                state, lim, cfg, lambda s, _: plan_move(s, target, lim, target_velocity=v)
            )
            if successor is not None and v != 0.0:
                after_target, after_lim = successor
                stop = plan_velocity(State(target, v), 0.0, after_lim)
                if abs(stop.at(stop.duration)[0] - target) > abs(after_target - target):
                    return None  # it could not stop at its own target in time
            return traj
        except PlanningError:
            return None

    # The join cannot be faster than full acceleration reaches by the target, nor than the
    # successor can stop from within its distance: both bounds first, then a bisection.
    v_end = math.copysign(min(abs(v_end), _reachable(state, target, lim, v_end),
                              _stoppable(successor, target)), v_end)  # fmt: skip
    found = plan(v_end)
    if found is not None:
        return found
    lo, hi = 0.0, 1.0
    best = plan(0.0)
    if best is None:
        raise InputError(f"{what}: no move to {target:g} {cfg.unit} from "
                         f"{state.p:g} {cfg.unit} can be planned")  # fmt: skip
    for _ in range(_BLEND_BISECTIONS):
        mid = 0.5 * (lo + hi)
        got = plan(v_end * mid)
        if got is not None:
            lo, best = mid, got
        else:
            hi = mid
    return best


def _reachable(state: State, target: float, lim: Limits, v_end: float) -> float:
    """The speed full acceleration toward ``v_end`` reaches by ``target`` (inf: no bound)."""
    if v_end == 0.0:
        return 0.0
    try:
        speeding = plan_velocity(state, v_end, lim)
    except PlanningError:
        return math.inf
    t = speeding.time_at_position(target)
    return math.inf if t is None else abs(speeding.at(t)[1])


def _stoppable(successor: tuple[float, Limits] | None, target: float) -> float:
    """The speed from which the successor stops within its distance (by symmetry: the speed
    full deceleration, run backwards from rest, reaches over that distance)."""
    if successor is None:
        return math.inf
    after_target, after_lim = successor
    distance = abs(after_target - target)
    mirrored = Limits(vmax=after_lim.vmax, amax=after_lim.decel, jmax=after_lim.jmax)
    speeding = plan_velocity(State(0.0), after_lim.vmax, mirrored)
    t = speeding.time_at_position(distance)
    return math.inf if t is None else abs(speeding.at(t)[1])
