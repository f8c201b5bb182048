"""The compiled planner (setup.py, mypyc) against its pure-Python source, and its selection."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import controller.trajectory as trajectory
from controller.trajectory import native, planner, profile
from controller.trajectory import sync as sync_module
from controller.trajectory.types import Limits, PlanningError, State

COMPILED, WHY = native.compiled_modules()
needs_compiled = pytest.mark.skipif(COMPILED is None, reason=f"the planner runs {WHY}")


def test_the_planner_is_compiled_where_a_compiler_was_there_to_build_it() -> None:
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler here: the package installs as pure Python")
    if os.environ.get("MOTION_PURE_PYTHON"):
        pytest.skip("MOTION_PURE_PYTHON is set")
    assert trajectory.IMPLEMENTATION == "compiled (mypyc)", trajectory.IMPLEMENTATION
    assert trajectory.plan_move is not planner.plan_move  # the compiled one is exported


@needs_compiled
def test_the_compiled_api_keeps_its_docstrings_and_signatures() -> None:
    """mypyc drops docstrings: help(plan_move) showed nothing in the compiled build."""
    import inspect

    for name in ("plan_move", "plan_sync", "plan_velocity", "sync_mode", "bounded"):
        source = getattr(planner if hasattr(planner, name) else sync_module, name)
        exported = getattr(trajectory, name)
        assert exported is not source and source.__doc__ and exported.__doc__ == source.__doc__
        assert inspect.signature(exported) == inspect.signature(source)
    assert trajectory.Trajectory.__doc__ == profile.Trajectory.__doc__
    assert trajectory.Trajectory is COMPILED["profile"].Trajectory  # type: ignore[index]


@needs_compiled
def test_compiled_and_pure_plans_are_the_same_to_the_last_bit() -> None:
    """The same source, compiled: the same floating-point operations in the same order."""
    assert COMPILED is not None
    fast = COMPILED["planner"]
    rng = np.random.default_rng(3)
    for _ in range(2000):
        vmax, amax, jmax, dmax = 10.0 ** rng.uniform(-2, 2, 4)
        lim = Limits(vmax=vmax, amax=amax, jmax=jmax, dmax=dmax if rng.random() < 0.3 else None)
        start = State(rng.normal(), rng.uniform(-0.9, 0.9) * vmax, rng.uniform(-0.9, 0.9) * amax)
        target = float(rng.normal() * 10.0)
        vt = float(rng.uniform(-0.9, 0.9) * vmax) if rng.random() < 0.3 else 0.0
        try:
            ours = planner.plan_move(start, target, lim, target_velocity=vt)
        except PlanningError as err:
            with pytest.raises(PlanningError, match=str(err)[:20]):
                fast.plan_move(start, target, lim, target_velocity=vt)
            continue
        theirs = fast.plan_move(start, target, lim, target_velocity=vt)
        assert theirs.duration == ours.duration
        assert [tuple(s) for s in theirs.segments] == [tuple(s) for s in ours.segments]
        t = float(rng.uniform(0.0, ours.duration))
        assert theirs.at(t) == ours.at(t)
    starts = [State(0.0, 0.1, 0.0), State(1.0, -0.2, 0.1), State()]
    ends = [1.0, -2.0, 0.5]
    lim = Limits(vmax=1.0, amax=2.0, jmax=10.0)
    for sync in ("phase", "time"):
        ours_sync = sync_module.plan_sync(starts, ends, lim, sync)
        theirs_sync = COMPILED["sync"].plan_sync(starts, ends, lim, sync)
        assert [t.duration for t in theirs_sync] == [t.duration for t in ours_sync]


@needs_compiled
def test_the_compiled_planner_refuses_bad_input_with_the_same_errors() -> None:
    assert COMPILED is not None
    fast = COMPILED["planner"]
    lim = Limits(vmax=1.0, amax=1.0, jmax=1.0)
    for args, name in (
        ((State(), None, lim), "target"),
        ((State(), "1", lim), "target"),
        (("start", 1.0, lim), "start"),
        ((State(), 1.0, "limits"), "limits"),
        ((State(), float("nan"), lim), "target"),
    ):
        with pytest.raises(PlanningError, match=name):
            fast.plan_move(*args)
    with pytest.raises(PlanningError, match="minimum_duration"):
        fast.plan_move(State(), 1.0, lim, minimum_duration="long")
    with pytest.raises(PlanningError, match="sync"):
        COMPILED["sync"].plan_sync([State()], [1.0], lim, sync=3)
    with pytest.raises(PlanningError, match="velocity"):
        fast.plan_velocity(State(), None, lim)


@needs_compiled
def test_samples_of_arrays_go_through_the_same_polynomial() -> None:
    assert COMPILED is not None
    traj = COMPILED["planner"].plan_move(State(), 3.0, Limits(vmax=1.0, amax=2.0, jmax=10.0))
    pure = planner.plan_move(State(), 3.0, Limits(vmax=1.0, amax=2.0, jmax=10.0))
    ts = np.linspace(-0.5, traj.duration + 0.5, 501)
    assert np.array_equal(traj.sample(ts), pure.sample(ts))
    assert isinstance(pure, profile.Trajectory)


def test_a_compiled_copy_older_than_its_source_is_not_used(monkeypatch) -> None:
    """Edited sources run as they are: a compiled copy stamped with another source's digest
    is passed over, and the reason says to reinstall."""
    if COMPILED is None:
        pytest.skip(f"the planner runs {WHY}")
    real = native.source_digest
    monkeypatch.setattr(native, "source_digest",
                        lambda name: "0" * 64 if name == "shapes" else real(name))  # fmt: skip
    modules, why = native.compiled_modules()
    assert modules is None and "shapes" in why and "reinstall" in why


def test_motion_pure_python_chooses_the_source() -> None:
    code = "import controller.trajectory as t; print(t.IMPLEMENTATION, t.plan_move.__module__)"
    env = dict(os.environ, MOTION_PURE_PYTHON="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout  # fmt: skip
    assert out.split() == ["pure", "Python", "(MOTION_PURE_PYTHON", "is", "set)",
                           "controller.trajectory.planner"]  # fmt: skip
