"""The feed override (controller/feed.py): a change replans the running move on its path, every
commanded sample inside the axis's limits through the change, 0 % a halt on the path that holds
the move in charge until resumed; read off the commanded states cycle by cycle."""

from __future__ import annotations

import numpy as np
import pytest

from controller import feed, program
from controller.clock import SimClock
from controller.direct import LocalClient
from controller.errors import InputError
from controller.machine import Machine
from controller.session import Session
from controller.trajectory import State, Trajectory, plan_move
from tests.conftest import make_multi_config

CFG = make_multi_config({"name": "x"}, {"name": "y", "cia402": {"node_id": 2}})
LIM = CFG.axis("x").limits
PERIOD_S = CFG.loop.period_ms / 1e3
SLACK = 1e-6  # relative: rounding


class Run:
    """An in-process machine on the embedded simulator, recording every commanded state."""

    def __init__(self) -> None:
        self.session = Session(CFG, clock=SimClock(), enable=False)
        self.samples: list[tuple[float, ...]] = []

    def __enter__(self) -> Run:
        self.session.__enter__()
        self.machine = Machine(self.session).__enter__()
        self.machine.start()
        self.client = LocalClient(self.session, self.machine)
        self.client.call("enable")
        previous = self.session.runtime.on_cycle
        x, y = self.session.axis("x"), self.session.axis("y")

        def record(now_ns: int) -> None:
            if previous is not None:
                previous(now_ns)
            self.samples.append((now_ns / 1e9, *x._cmd, *y._cmd))

        self.session.runtime.on_cycle = record
        return self

    def __exit__(self, *exc: object) -> None:
        self.machine.__exit__(*exc)
        self.session.__exit__(*exc)

    def until(self, done, timeout_s: float = 60.0) -> None:
        assert self.session.run_until(done, timeout_s), "timed out"

    def array(self) -> np.ndarray:
        return np.array(self.samples)


def _within_limits(t: np.ndarray, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> None:
    """Velocity and acceleration as commanded, and the jerk between cycles, inside the axis's
    limits on every sample."""
    assert np.abs(v).max() <= LIM.vmax * (1 + SLACK)
    assert np.abs(a).max() <= max(LIM.amax, LIM.decel) * (1 + SLACK)
    jerk = np.diff(a) / np.diff(t)
    assert np.abs(jerk).max() <= LIM.jmax * (1 + 1e-3)
    assert np.all(np.abs(np.diff(p)) <= np.abs(v[1:]) * PERIOD_S + LIM.amax * PERIOD_S**2)


def test_slowing_to_half_replans_the_move_and_it_arrives_at_half_speed() -> None:
    with Run() as r:
        given = r.client.call("move", axis="x", target=800.0)
        x = r.session.axis("x")
        r.until(lambda: x.cmd.p > 100.0)
        assert r.client.call("override", percent=50)["override_pct"] == 50
        r.until(lambda: x.cmd.p > 300.0)
        cruise = abs(x.cmd.v)
        done = r.client.call("wait", seq=given["seq"])
        assert done["outcome"] == "done"
        assert done["report"]["actual_position"] == pytest.approx(800, abs=0.01)
        assert cruise == pytest.approx(0.5 * LIM.vmax, rel=1e-6)
        s = r.array()
        _within_limits(s[:, 0], s[:, 1], s[:, 2], s[:, 3])
        assert np.all(np.diff(s[:, 1]) >= -1e-9)  # the path is kept: never back, no overshoot
        assert s[:, 1].max() <= 800.0 + 1e-6
        # A move given now is planned under the override too.
        r.client.call("move", axis="x", target=700.0)
        r.until(lambda: abs(x.cmd.v) > 0.45 * LIM.vmax or not x.moving, 30.0)
        r.until(lambda: not x.moving)
        assert r.array()[:, 2].min() >= -0.5 * LIM.vmax * (1 + SLACK)


def test_pause_halts_on_the_path_holds_the_move_and_resume_goes_on_from_there() -> None:
    with Run() as r:
        given = r.client.call("move", axis="x", target=-600.0)
        x = r.session.axis("x")
        r.until(lambda: x.cmd.p < -200.0)
        r.client.call("pause")
        r.until(lambda: x.cmd.v == 0.0 and x.cmd.a == 0.0)
        held = x.cmd.p
        assert -600.0 < held < -200.0
        status = r.client.call("status")
        assert status["feed"] == {"override_pct": 0.0, "paused": True}
        assert status["axes"][0]["paused"] is True and status["axes"][0]["axis_state"] == "MOVING"
        r.session.run_until(lambda: False, 1.0)  # held: the move stays in charge, undecided
        assert x.cmd.p == held and x.ledger.active_seq == given["seq"]
        r.client.call("resume")
        done = r.client.call("wait", seq=given["seq"])
        assert done["outcome"] == "done"
        assert done["report"]["actual_position"] == pytest.approx(-600, abs=0.01)
        s = r.array()
        _within_limits(s[:, 0], s[:, 1], s[:, 2], s[:, 3])
        assert np.all(np.diff(s[:, 1]) <= 1e-9) and s[:, 1].min() >= -600.0 - 1e-6


def test_a_coordinated_move_slowed_and_sped_up_stays_on_its_line() -> None:
    with Run() as r:
        given = r.client.call("move", targets={"x": 600.0, "y": 300.0})
        x = r.session.axis("x")
        r.until(lambda: x.cmd.p > 150.0)  # at full speed (x leads): slowing must brake first
        r.client.call("override", percent=20)
        r.until(lambda: x.cmd.p > 250.0)
        r.client.call("override", percent=150)  # above 100: capped at the axes' own limits
        done = r.client.call("wait", seq=given["seq"])
        assert done["outcome"] == "done"
        s = r.array()
        for col in (1, 4):  # x and y, each inside its limits
            _within_limits(s[:, 0], s[:, col], s[:, col + 1], s[:, col + 2])
        np.testing.assert_allclose(s[:, 4], s[:, 1] / 2.0, atol=1e-6)  # y = x / 2 throughout
        assert s[-1, 1] == pytest.approx(600.0) and s[-1, 4] == pytest.approx(300.0)


def test_a_blended_program_paused_between_waypoints_resumes_without_going_back() -> None:
    with Run() as r:
        steps = [{"move": {"x": 200.0}}, {"move": {"x": 400.0}, "buffer": "blend_high"},
                 {"move": {"x": 100.0}, "buffer": "blend_low"}]  # fmt: skip
        number = r.client.call("run", program={"step": steps})["program"]
        x = r.session.axis("x")

        def follow(done) -> None:  # the program runs while the client waits on it
            while not done():
                r.client.call("wait", program=number, timeout_s=0.01)

        follow(lambda: x.cmd.p > 190.0)  # just before the first waypoint, at speed
        r.client.call("pause")
        follow(lambda: x.cmd.v == 0.0 and x.cmd.a == 0.0)
        assert 190.0 < x.cmd.p < 400.0  # on the path: past the first waypoint, maybe
        r.client.call("override", percent=80)  # resumes, at 80 %
        while not (result := r.client.call("wait", program=number))["done"]:
            pass
        assert result["outcome"] == "done"
        s = r.array()
        _within_limits(s[:, 0], s[:, 1], s[:, 2], s[:, 3])
        top = int(np.argmax(s[:, 1]))
        assert s[top, 1] == pytest.approx(400.0, abs=1e-6)  # out to 400 and back, no detour
        assert np.all(np.diff(s[: top + 1, 1]) >= -1e-9) and np.all(np.diff(s[top:, 1]) <= 1e-9)


@pytest.mark.parametrize("percent", [-1, 150.5, float("nan"), "fast", True, None])
def test_a_bad_override_is_refused_and_changes_nothing(percent) -> None:
    with Run() as r:
        with pytest.raises(InputError, match=r"override|percent"):
            r.client.call("override", percent=percent)
        assert r.client.call("status")["feed"] == {"override_pct": 100.0, "paused": False}


def test_a_pause_inside_a_blended_corner_halts_just_after_it_on_the_next_line() -> None:
    with Run() as r:
        steps = [{"move": {"x": 100.0, "y": 0.0}},
                 {"move": {"x": 100.0, "y": 100.0}, "blend_tolerance": 2.0}]  # fmt: skip
        number = r.client.call("run", program={"step": steps})["program"]
        x, y = r.session.axis("x"), r.session.axis("y")

        def follow(done) -> None:
            while not done():
                r.client.call("wait", program=number, timeout_s=0.002)

        follow(lambda: y.cmd.p > 0.0 and x.cmd.v > 1.0)  # inside the blend: both move
        r.client.call("pause")
        follow(lambda: x.cmd.v == y.cmd.v == 0.0 and x.cmd.a == y.cmd.a == 0.0)
        assert x.cmd.p == pytest.approx(100.0, abs=1e-9) and 0.0 < y.cmd.p < 100.0  # on x = 100
        r.client.call("resume")
        while not (result := r.client.call("wait", program=number))["done"]:
            pass
        assert result["outcome"] == "done"
        s = r.array()
        for col in (1, 4):
            _within_limits(s[:, 0], s[:, col], s[:, col + 1], s[:, col + 2])
        corner = np.hypot(s[:, 1] - 100.0, s[:, 4]).min()
        assert 1.0 < corner <= 2.0 + 1e-9  # the corner was blended, within its tolerance
        assert s[-1, 1] == pytest.approx(100.0) and s[-1, 4] == pytest.approx(100.0)


def _on_the_line(s: np.ndarray) -> None:
    """Every commanded sample of y is x / 2 (the line to (600, 300)), each axis inside its
    limits throughout."""
    for col in (1, 4):
        _within_limits(s[:, 0], s[:, col], s[:, col + 1], s[:, col + 2])
    np.testing.assert_allclose(s[:, 4], s[:, 1] / 2.0, atol=1e-6)


@pytest.mark.parametrize("axis", [None, "x", "y"])
def test_a_stop_of_a_coordinated_move_comes_to_rest_on_its_line(axis) -> None:
    """Stopping every axis of a coordinated move, or any one of them, brings all of them to
    rest on its line, each at its own limits: each stopping by itself left the line by
    1.5 mm (x at 160.2, y at 78.6 for 80.1), and a stop of one let the other go on to its
    target (220 mm off the line)."""
    with Run() as r:
        given = r.client.call("move", targets={"x": 600.0, "y": 300.0})
        x, y = r.session.axis("x"), r.session.axis("y")
        r.until(lambda: x.cmd.p > 150.0)  # at full speed
        stops = r.client.call("stop", axis=axis)["stops"]
        for stop in stops:
            assert r.client.call("wait", seq=stop["seq"])["outcome"] == "done"
        r.until(lambda: not x.moving and not y.moving)
        assert r.client.call("wait", seq=given["seq"])["outcome"] == "superseded"
        s = r.array()
        _on_the_line(s)
        assert 150.0 < s[-1, 1] < 600.0 and s[-1, 2] == 0.0 and s[-1, 5] == 0.0


def test_switching_off_during_a_coordinated_move_stops_it_on_its_line_first() -> None:
    """The way out (``motion off``, a shutdown) stops a moving axis before switching it
    off: a coordinated move, on its line."""
    with Run() as r:
        r.client.call("move", targets={"x": 600.0, "y": 300.0})
        x, y = r.session.axis("x"), r.session.axis("y")
        r.until(lambda: x.cmd.p > 150.0)
        r.machine.disable(["x", "y"])
        r.until(lambda: x.switched_off and y.switched_off)
        s = r.array()
        _on_the_line(s)
        assert 150.0 < s[-1, 1] < 600.0


def test_a_motion_planned_when_queued_is_not_planned_again_in_the_cycle() -> None:
    """``feed.Prepared``: the plan made as a command is queued is the one its cycle starts,
    where the axes are commanded where they were and the override is the same (a long plan,
    a blended path, held the loop past its deadlines when it was made again in the cycle);
    from another start, or under another override, it is planned again (and fed)."""
    made: list[tuple[float, ...]] = []

    def plan(starts: list[State]) -> tuple[list[Trajectory], feed.Remainder | None]:
        made.append(tuple(s.p for s in starts))
        rest = feed.Legs(CFG.axis("x"), starts[0].p, [program.Leg(50.0, LIM)])
        return [plan_move(starts[0], 50.0, LIM)], rest

    prepared = feed.Prepared(plan, [State(0.0)], 1.0, "test")
    (first,), _ = prepared.at([State(0.0)], 1.0)
    assert made == [(0.0,)]  # (planned once, when queued)
    assert first.duration == pytest.approx(plan_move(State(0.0), 50.0, LIM).duration)
    (moved,), _ = prepared.at([State(10.0)], 1.0)
    assert made == [(0.0,), (10.0,)] and moved.at(0.0)[0] == 10.0
    (slowed,), _ = prepared.at([State(0.0)], 0.5)
    assert len(made) == 3 and slowed.duration == pytest.approx(2.0 * first.duration, rel=1e-6)


def test_a_program_path_is_planned_outside_the_cycle(monkeypatch) -> None:
    """A blended path of 40 corners and a blended chain of one axis: neither is planned
    inside a cycle (there one took 63 ms of a 2 ms cycle for 100 corners); each runs."""
    zigzag = [{"move": {"x": 2.0 * (i % 2), "y": 0.5 * i}, "blend_tolerance": 0.5}
              for i in range(1, 41)]  # fmt: skip
    chain = [{"move": {"x": 5.0 + i}, "buffer": "blend_low"} for i in range(10)]
    chain[0].pop("buffer")  # (it starts from the path's end at rest)
    with Run() as run:
        plans_made = _plans_made(monkeypatch, run, program, ("path", "chain"))
        given = run.client.call("run", program={"step": [{"move": {"x": 0.0, "y": 0.0}},
                                                         *zigzag, *chain]})  # fmt: skip
        result = _until_done(run, given)
    assert result["outcome"] == "done", result
    assert [r["blended"] for r in result["reports"]].count(True) == 49  # (40 + 9 blends)
    assert run.samples[-1][1] == pytest.approx(14.0)  # x (after the time): the chain's end
    assert plans_made and not any(plans_made), plans_made


def _plans_made(monkeypatch, run: Run, module: object, names: tuple[str, ...]) -> list[bool]:
    """For each call of ``module``'s functions ``names`` from now on, whether it was made
    inside a cycle (the loop's cycle function, wrapped, raises a flag while it runs)."""
    in_cycle = [False]
    loop = run.session.loop
    cycle = loop.cycle

    def marked(now_ns: int) -> int | None:
        in_cycle[0] = True
        try:
            return cycle(now_ns)
        finally:
            in_cycle[0] = False

    loop.cycle = marked
    made: list[bool] = []
    for name in names:
        real = getattr(module, name)

        def spy(*args, real=real, **kwargs):
            made.append(in_cycle[0])
            return real(*args, **kwargs)

        monkeypatch.setattr(module, name, spy)
    return made


def _until_done(run: Run, given: dict) -> dict:
    while not (result := run.client.call("wait", program=given["program"],
                                         timeout_s=1.0))["done"]:  # fmt: skip
        pass
    return result


def _path_program(corners: int) -> dict:
    zigzag = [{"move": {"x": 200.0 * (i % 2), "y": 20.0 * i}, "blend_tolerance": 0.5}
              for i in range(1, corners + 1)]  # fmt: skip
    return {"step": [{"move": {"x": 0.0, "y": 0.0}}, *zigzag]}


def test_an_override_of_a_long_path_is_replanned_ahead_not_inside_a_cycle(monkeypatch) -> None:
    """50 % given on a path of 12 blended corners, halfway along a segment: the rest of the
    path is replanned outside the loop, from where the axes will be a few cycles on, and
    taken in that cycle (inside it, a path of 100 corners took 52 ms of one 2 ms cycle: 29
    deadlines missed while the axes moved); the path then runs at half speed, inside the
    limits, to its end."""
    from controller import blend

    with Run() as run:
        plans_made = _plans_made(monkeypatch, run, blend, ("plan_path",))
        given = run.client.call("run", program=_path_program(12))
        y = run.session.axis("y")
        run.until(lambda: y.cmd.p > 50.0)  # (halfway from the 2nd corner to the 3rd)
        before = len(plans_made)
        run.client.call("override", percent=50)
        result = _until_done(run, given)
    assert result["outcome"] == "done", result
    assert len(plans_made) > before and not any(plans_made[before:]), plans_made
    s = run.array()
    for col in (1, 4):
        _within_limits(s[:, 0], s[:, col], s[:, col + 1], s[:, col + 2])
    assert s[-1, 1] == pytest.approx(0.0) and s[-1, 4] == pytest.approx(240.0)
    assert np.all(np.diff(s[:, 4]) >= -1e-9)  # y never goes back: the path is kept
    late = s[:, 4] > 100.0  # well after the change: each axis at most at half its vmax
    assert np.abs(s[late][:, [2, 5]]).max() <= 0.5 * LIM.vmax * (1 + 1e-6)


def test_a_stop_given_before_a_planned_ahead_override_is_taken_stays_a_stop() -> None:
    """A replan made ahead is taken only where the axes still run the move it was made of,
    along the same trajectories: a stop given right after the override wins, and the
    axis stays at rest (the switch does not set it moving again)."""
    with Run() as run:
        given = run.client.call("move", axis="x", target=800.0)
        x = run.session.axis("x")
        run.until(lambda: x.cmd.p > 100.0)
        run.client.call("override", percent=50)
        (stop,) = run.client.call("stop", axis="x")["stops"]
        assert run.client.call("wait", seq=stop["seq"])["outcome"] == "done"
        held = x.cmd.p
        run.session.run_until(lambda: False, 0.5)
        assert x.cmd.v == 0.0 and x.cmd.p == held and not x.moving
        assert run.client.call("wait", seq=given["seq"])["outcome"] == "superseded"


def test_a_long_path_paused_and_resumed_is_replanned_in_no_cycle(monkeypatch) -> None:
    """Resuming a paused path replans all of its rest: from where the axes are held, ahead
    of the cycle that takes it, as any change; the path then runs to its end."""
    from controller import blend

    with Run() as run:
        plans_made = _plans_made(monkeypatch, run, blend, ("plan_path",))
        given = run.client.call("run", program=_path_program(12))
        x, y = run.session.axis("x"), run.session.axis("y")
        run.until(lambda: y.cmd.p > 50.0)
        run.client.call("pause")
        run.until(lambda: x.cmd.v == 0.0 and y.cmd.v == 0.0 and x.cmd.a == 0.0)
        before = len(plans_made)
        run.client.call("resume")
        result = _until_done(run, given)
    assert result["outcome"] == "done", result
    assert len(plans_made) > before and not any(plans_made[before:]), plans_made
    s = run.array()
    assert s[-1, 1] == pytest.approx(0.0) and s[-1, 4] == pytest.approx(240.0)
    assert np.all(np.diff(s[:, 4]) >= -1e-9)


def test_a_move_slowed_too_near_its_target_to_stop_in_time_is_not_taken_past_it(caplog):
    """A move to 20 mm at full speed, slowed to 50 % at 10 mm: under the new limits it could
    not stop before 30.2 mm (and came back). It goes on as planned, on its target, and the
    log says why; the next move is planned under the override."""
    with Run() as run:
        given = run.client.call("move", axis="x", target=20.0)
        x = run.session.axis("x")
        run.until(lambda: x.cmd.p > 10.0)
        run.client.call("override", percent=50)
        done = run.client.call("wait", seq=given["seq"])
        assert done["outcome"] == "done"
        assert done["report"]["actual_position"] == pytest.approx(20.0, abs=0.01)
        s = run.array()
        assert s[:, 1].max() <= 20.0 + 1e-6
        assert "cannot stop in time" in caplog.text and "past 20 mm" in caplog.text
        run.client.call("move", axis="x", target=0.0)
        run.until(lambda: not x.moving)
        back = run.array()[len(s) :]  # the move back: under the override, at half speed
        assert np.abs(back[:, 2]).max() == pytest.approx(0.5 * LIM.vmax, rel=1e-6)


def test_a_path_slowed_near_a_corner_keeps_its_tolerance() -> None:
    """A zigzag of short segments at full speed, slowed to 50 %: replanned there, it ran
    10.5 mm past its corner (blend_tolerance 0.5). A segment too short to slow down before
    its waypoint is left as planned, the override taken from a later one where it can."""
    steps = [{"move": {"x": 20.0 * (i % 2), "y": 5.0 * i}, "blend_tolerance": 0.5}
             for i in range(1, 9)]  # fmt: skip
    with Run() as run:
        given = run.client.call("run", program={"step": [{"move": {"x": 0.0, "y": 0.0}},
                                                         *steps]})  # fmt: skip
        y = run.session.axis("y")
        run.until(lambda: y.cmd.p > 2.5)
        run.client.call("override", percent=50)
        result = _until_done(run, given)
    assert result["outcome"] == "done", result
    s = run.array()
    pts = np.column_stack([s[:, 1], s[:, 4]])
    corners = [(0.0, 0.0)] + [(20.0 * (i % 2), 5.0 * i) for i in range(1, 9)]
    off = np.min([_to_segment(pts, corners[k], corners[k + 1]) for k in range(8)], axis=0)
    assert off.max() <= 0.5 + 1e-6, off.max()
    assert pts[:, 0].min() >= -1e-6 and pts[:, 0].max() <= 20.0 + 1e-6


def _to_segment(points: np.ndarray, a: tuple, b: tuple) -> np.ndarray:
    """Each point's distance to the segment from ``a`` to ``b``."""
    a_, d = np.array(a), np.array(b) - np.array(a)
    t = np.clip((points - a_) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(points - (a_ + np.outer(t, d)), axis=1)


def test_a_replan_made_ahead_whose_cycle_passed_is_made_again_in_the_cycle() -> None:
    """The loop can run late past the cycle a replan was made for (a pause of the machine):
    the axes are then no longer where it was planned from, and the move is replanned in the
    cycle from where they are, with those already waiting (two moves here, each alone)."""
    with Run() as run:
        rt = run.session.runtime
        x, y = run.session.axis("x"), run.session.axis("y")
        moves = [run.client.call("move", axis=a.name, target=800.0) for a in (x, y)]
        run.until(lambda: x.cmd.p > 100.0)
        past_ns = x.cmd_ns - rt.cfg.loop.period_ns  # (a cycle that has run already)
        for a in (x, y):
            ahead = rt._ahead(a.fed(), [a], 0.5, past_ns)
            assert ahead is not None and not ahead.holds()
            rt._feed_ahead.append(ahead)
        rt.feed = x.feed = y.feed = 0.5
        run.until(lambda: x.cmd.p > 400.0)
        assert abs(x.cmd.v) == pytest.approx(0.5 * LIM.vmax, rel=1e-6)
        assert abs(y.cmd.v) == pytest.approx(0.5 * LIM.vmax, rel=1e-6)
        assert not rt._feed_ahead and not rt._feed_waiting
        for given in moves:
            assert run.client.call("wait", seq=given["seq"])["outcome"] == "done"
        s = run.array()
        for col in (1, 4):
            _within_limits(s[:, 0], s[:, col], s[:, col + 1], s[:, col + 2])
            assert s[:, col].max() <= 800.0 + 1e-6
