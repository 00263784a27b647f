"""One control tick: the set on the chair, shared control, two rates, steering."""

from __future__ import annotations

import itertools
import math

import pytest

from paretochair.daemon.commands.demo import shipped_set_path
from paretochair.daemon.envelope import Motion, SafetyEnvelope, Source
from paretochair.daemon.inputs import PreferenceRequest
from paretochair.daemon.policy_runner import check_set
from paretochair.daemon.service import build_runner
from paretochair.daemon.tick import Controller
from paretochair.drivers.messages import Mode
from paretochair.policies.errors import ParetoSetError
from paretochair.policies.setfile import load_set_file

from .ticks import FREE, config, limits, tick, timing

SET = load_set_file(shipped_set_path())


def controller(cfg=None, **kw):
    cfg = cfg if cfg is not None else config()
    t = timing(cfg)
    runner = build_runner(SET.pset, SET.sha256, cfg, limits(), t)
    return Controller(cfg, t, limits(), runner, latched=False, **kw)


def ready(c, start=0.0, n=5, **inputs):
    out = []
    for k in range(n):
        out.append(c.tick(tick(start + k * 0.02, **inputs)))
    return out


def test_policies_step_at_the_sets_period_within_the_command_ticks():
    c = controller()
    decisions = ready(c, n=100)
    steps = [d.now for d in decisions if d.policy_stepped]
    gaps = [round(b - a, 9) for a, b in itertools.pairwise(steps)]
    # 50 ms policy period on 20 ms ticks: steps 60 ms and 40 ms apart, 50 ms on average
    assert set(gaps) <= {0.04, 0.06}
    assert (steps[-1] - steps[0]) / (len(steps) - 1) == pytest.approx(0.05, abs=0.002)


@pytest.mark.safety("SR-SHARED-01")
def test_shared_control_never_exceeds_or_turns_round_the_users_command():
    c = controller()
    ready(c)
    v_j, w_j = c.joystick_command(tick(0.0, joystick=(0, 50)).joystick)
    for v_p, w_p in [(0.6, 0.7), (0.0, -0.7), (0.2, 0.0)]:
        c.runner.output = (v_p, w_p)
        m = c._motion(Mode.SHARED, tick(1.0, joystick=(0, 50)))
        assert 0.0 <= m.v <= v_j + 1e-12
        room = 0.5 * math.radians(45) * abs(v_j) / 0.6
        assert abs(m.omega - w_j) <= room + 1e-12
        assert m.source is Source.SHARED
    neutral = c._motion(Mode.SHARED, tick(1.0, joystick=(0, 0)))
    assert (neutral.v, neutral.omega) == (0.0, 0.0)
    back = c._motion(Mode.SHARED, tick(1.0, joystick=(0, -50)))
    assert back.v == 0.0  # policies never reverse: not even the user's reverse in shared


def test_the_joystick_maps_linearly_beyond_the_dead_band():
    c = controller()
    js = lambda x, y: tick(0.0, joystick=(x, y)).joystick  # noqa: E731
    assert c.joystick_command(js(0, 5)) == (0.0, 0.0)
    assert c.joystick_command(js(0, 100))[0] == pytest.approx(0.6)
    assert c.joystick_command(js(0, -100))[0] == pytest.approx(-0.3)
    assert c.joystick_command(js(100, 0))[1] == pytest.approx(-math.radians(45))
    assert c.joystick_command(js(0, 52.5))[0] == pytest.approx(0.3)


@pytest.mark.safety("SR-SET-01")
def test_a_set_for_another_chair_is_refused():
    cfg = config()
    t = timing(cfg)
    check_set(SET.pset, cfg, limits(), SET.sha256, t.command)
    faster = type(cfg).model_validate_json(
        cfg.model_dump_json().replace('"v_max":0.6,"omega', '"v_max":0.5,"omega', 1)
    )
    with pytest.raises(ParetoSetError, match="v_max"):
        check_set(SET.pset, faster, limits(), SET.sha256, t.command)
    with pytest.raises(ParetoSetError, match=r"written for another Pareto set|not of this set"):
        check_set(
            SET.pset,
            cfg,
            limits(policies={"set_sha256": "0" * 64, "allowed": [1]}),
            SET.sha256,
            t.command,
        )
    with pytest.raises(ParetoSetError, match="shorter than the command period"):
        check_set(SET.pset, cfg, limits(), SET.sha256, 0.1)


@pytest.mark.safety("SR-LIMITS-01")
def test_an_excluded_policy_is_never_selected():
    cfg = config()
    t = timing(cfg)
    careful, fast = (p.target for p in cfg.modes.presets[:2])  # the first is in force at start
    every = build_runner(SET.pset, SET.sha256, cfg, limits(), t)
    slow, quick = every.select(careful), every.select(fast)
    assert isinstance(slow, int)
    assert isinstance(quick, int)
    assert slow != quick
    lim = limits(policies={"set_sha256": SET.sha256, "allowed": [slow]})
    runner = build_runner(SET.pset, SET.sha256, cfg, lim, t)
    assert runner.select(careful) == slow
    refusal = runner.select(fast)
    assert refusal == f"policy {quick} is excluded by the clinician's limits"


@pytest.mark.safety("SR-POLICY-01")
def test_a_nan_policy_output_holds_in_autonomous_mode():
    c = controller()
    c.modes.mode = Mode.AUTONOMOUS
    c.runner.output = (math.nan, 0.0)
    c.runner.output_ok = False
    c.runner._next = 10**9  # no policy step overwrites it
    d = c.tick(tick(0.0, enable=True))
    assert not d.command.drive_enable
    assert "policy_output" in d.faults


@pytest.mark.safety("SR-ZONE-07")
def test_a_policy_is_steered_round_an_obstacle_but_a_joystick_only_slowed():
    cfg = config()
    t = timing(cfg)
    # a post ahead and a little to the right (segment 1 edge and centre)
    ranges = (FREE, 0.45, 0.55, FREE, FREE)
    outs = {}
    for source in (Source.POLICY, Source.JOYSTICK):
        env = SafetyEnvelope(cfg, t)
        res = env.apply(tick(0.0, ranges=ranges), Motion(0.5, 0.0, source), frozenset())
        for k in range(1, 40):
            res = env.apply(tick(k * 0.02, ranges=ranges), Motion(0.5, 0.0, source), frozenset())
        outs[source] = res
    assert outs[Source.JOYSTICK].omega == 0.0
    assert outs[Source.POLICY].omega > 0.0  # steered left, away from it
    assert "(steered)" in (outs[Source.POLICY].limited_by or "")


@pytest.mark.safety("SR-DWELL-01")
def test_a_newer_pending_preference_replaces_an_older_one():
    c = controller()
    ready(c)
    a = PreferenceRequest("u", "a", (("contacts", 1.0), ("laps", 0.85), ("power", 0.2)), "t")
    b = PreferenceRequest("u", "b", (("contacts", 1.0), ("laps", 0.6), ("power", 0.45)), "t")
    d = c.tick(tick(0.2, requests=(a, b)))
    decided = [o.request_id for o in d.outcomes]
    later = [o.request_id for x in ready(c, 0.22, 5) for o in x.outcomes]
    assert "b" in decided + later
    assert "a" not in decided + later
