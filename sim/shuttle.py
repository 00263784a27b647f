"""The shuttle-run of paper §4.2: the rules every backend follows, and its rewards.

One definition, used by the pymunk backend and the fast batched kernel alike, so that
the two agree by construction. One control step of length ``dt`` (the world's control
period) for one chair is, in this order:

1. **Sense.** Cast the laser's rays from the mount point at the current pose; a ray
   reads the distance to the first obstacle edge it meets, or ``laser.range`` if none
   within range. With ``noise.range_std > 0`` each ray gets Gaussian noise, then is
   clipped to [0, range]. The observation is the minimum over each segment's rays
   (segment 0 on the right).
2. **Act.** The policy maps (observation, hidden state) to a commanded (v_cmd, ω_cmd);
   an optional *command filter* (the daemon's safety envelope, for re-evaluating a final
   set "as deployed") may then replace it.
3. **Drive.** The applied velocities follow the command within the chair's limits:
   ``v += clip(v_cmd - v, -accel_max*dt, +accel_max*dt)``, then ``v`` is clipped to
   [-v_max, v_max]; likewise ω with ``alpha_max`` and ``omega_max``.
4. **Move.** Semi-implicit Euler, as pymunk integrates a body whose velocity is set at
   the start of the step: ``x += v cos(θ) dt; y += v sin(θ) dt; θ += ω dt``.
5. **Contact.** A step is a *contact step* when, after the move, the chair's footprint
   overlaps or touches an obstacle. Backends resolve contacts differently (pymunk by its
   physical collision response, the fast kernel by sliding the chair along the obstacle
   without entering it), so agreement between them is only promised on contact-free
   stretches.
6. **Odometry and power.** The measured velocities are the wheel speeds, i.e. the applied
   (v, ω) of step 3 (times ``1 + N(0, odometry_std)`` with noise) — a chair pushing
   against a wall still spins its wheels and still spends power. Power this step is
   ``alpha*|v| + beta*|ω|`` with the measured values (paper: α = β = 5; we use |ω|, as
   the paper's ω is a turn *rate* and turning either way costs power).
7. **Goal.** The first target is the goal G; when the chair's centre comes within
   ``goal_radius`` of the current target, one *lap* is counted and the target switches
   to the other end (S, then G again, ...). A lap is therefore one leg S→G or G→S, which
   is what R¹'s "+1000 per (alternating) goal reached" pays for.

At the end of a trial of ``steps`` steps (20,000 by default, undiscounted):

- R¹ = 1000 · laps + 1/(1 + d_G), d_G the distance to the current target; a trial with
  no lap also gets ``-no_goal_penalty`` (1000 by default) — the paper's "large penalty".
- R² = -1000 · (number of contact steps).
- R³ = -Σ (α|v| + β|ω|) over the steps.

They are reported as objectives in their natural senses: ``laps`` = R¹/1000 (max; the
fractional part is the end-of-trial shaping term), ``contacts`` = -R²/1000 (min),
``power`` = -R³ (min). A trial with no lap is also *infeasible* (constraint ``no-goal``,
violation 1): the penalty alone would not keep a chair that never moves out of the
front, since it is the best possible on power; with Deb's constrained domination every
chair that reaches a goal beats it. Contacts can be declared a constraint too
(``contacts_as_constraint``), then any contact step makes the trial infeasible.

**The deployable formulation** (:data:`DEPLOYABLE`, problem ``shuttle-run-deployable``),
next to the paper's, for a set the chair can drive under the daemon's safety envelope.
Under the paper's power, Σ(α|v| + β|ω|) is α·distance + β·angle turned, so energy per leg
does not depend on speed and the frugal end of the front drives one leg and parks. Here:

- power per step ``P = P0 + α|v| + k_v·v² + β|ω| + k_ω·ω²`` (P0 the electronics' draw
  while the chair is on); energy per metre ∝ P0/v + α + k_v·v is least at
  v* = √(P0/k_v), chosen 0.2 m/s (P0 = 1, k_v = 25, α = β = 5, k_ω = 0): a design choice,
  so that slower policies are dominated and parking pays P0 for nothing;
- objectives ``laps`` (max, a count, no shaping) and ``power_per_lap`` = the trial's total
  / max(laps, 1) (min): never averaged over completed legs only (one fast leg followed by
  parking would win); hypervolume reference point (laps, power_per_lap) = (0, steps·P at
  v_max and ω_max);
- constraints ``no-goal`` (graded as above), ``contacts`` (share of steps in contact) and
  ``stopping``: the share of steps at which the chair could not have stopped, with the
  reaction time, deceleration and margin of the envelope's stop zone, within the free
  distance straight ahead it could see (:func:`free_ahead`: from the segment minima,
  worst case over each segment's window, as the envelope assumes). A policy that grazes
  obstacles or turns at the last moment is thereby infeasible, as the envelope would
  hold it there.

Violations are *graded*, so that the search is not left on a plateau among infeasible
chairs (constrained domination compares infeasible solutions by their violation alone,
which would otherwise discard the paper's plateau-breaking 1/(1 + d_G) term):
``no-goal`` is d_G / (1 + d_G) ∈ (0, 1) for a trial without a lap — smaller the closer
the chair ended to its goal — and 0 otherwise; ``contacts`` is the share of the steps
spent in contact, in (0, 1], and 0 without contact.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..policies.arrays import FloatArray, IntArray
from ..policies.objectives import Constraint, Objective
from ..policies.paretoset import ChairLimits
from ..policies.rnn import RNNSpec, default_inputs, default_outputs
from .errors import SimError
from .world import World

#: A command filter: (v_cmd, omega_cmd, observation, applied_v, applied_omega) -> (v, omega).
#: A filter with state (the daemon's safety envelope) also has ``fork()``, returning a
#: fresh filter for one trial: :func:`trial_filter` gives every trial its own.
CommandFilter = Callable[[float, float, FloatArray, float, float], tuple[float, float]]


def trial_filter(command_filter: CommandFilter) -> CommandFilter:
    """The filter for one trial: a fresh copy of a stateful filter (``fork()``), else itself."""
    fork = getattr(command_filter, "fork", None)
    if callable(fork):
        fresh: CommandFilter = fork()
        return fresh
    return command_filter


@dataclass(frozen=True)
class ShuttleRules:
    """Trial length and reward constants of the shuttle-run."""

    steps: int = 20_000
    """Control steps per trial (paper: 20,000, "about 15 minutes in real time")."""
    alpha: float = 5.0
    """Power cost per m/s of forward speed, per step."""
    beta: float = 5.0
    """Power cost per rad/s of turn rate, per step."""
    goal_reward: float = 1000.0
    """R¹ per goal reached."""
    contact_penalty: float = 1000.0
    """R² magnitude per step in contact."""
    no_goal_penalty: float = 1000.0
    """Subtracted from R¹ when no goal was reached in the trial."""
    contacts_as_constraint: bool = False
    """If true, any contact step makes a trial infeasible (constraint ``contacts``)."""
    idle_power: float = 0.0
    """P0: power per step while the chair is on, whatever it does (deployable: the
    electronics' draw)."""
    speed_power: float = 0.0
    """k_v: power per (m/s)^2 of forward speed, per step (deployable: rolling and drive
    losses that grow with speed)."""
    turn_power: float = 0.0
    """k_omega: power per (rad/s)^2 of turn rate, per step."""
    deployable: bool = False
    """The deployable formulation (:data:`DEPLOYABLE`): objectives laps and power per lap,
    contacts and the stopping distance as constraints."""
    stop_reaction: float = 0.22
    """Stopping rule: reaction time before the chair brakes, s (the daemon's command
    period 20 ms + the motor's command time-out 200 ms: a dead daemon)."""
    stop_decel: float = 2.0
    """Stopping rule: deceleration of the brake, m/s^2 (the motor's hold deceleration)."""
    stop_margin: float = 0.05
    """Stopping rule: distance the chair must stop short of an obstacle, m."""
    stop_inflation: float = 0.02
    """Stopping rule: the footprint is grown by this on every side, m."""

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise SimError(f"ShuttleRules.steps must be >= 1, got {self.steps}")
        for name in (
            "alpha",
            "beta",
            "goal_reward",
            "contact_penalty",
            "no_goal_penalty",
            "idle_power",
            "speed_power",
            "turn_power",
            "stop_reaction",
            "stop_margin",
            "stop_inflation",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise SimError(f"ShuttleRules.{name} must be finite and >= 0, got {value}")
        if not (math.isfinite(self.stop_decel) and self.stop_decel > 0):
            raise SimError(f"ShuttleRules.stop_decel must be finite and > 0, got {self.stop_decel}")

    def step_power(self, v_measured: float, omega_measured: float) -> float:
        """Rule 6: the power of one step of the measured speeds,
        ``P0 + alpha*|v| + k_v*v^2 + beta*|omega| + k_omega*omega^2`` (the paper's: P0 = k_v
        = k_omega = 0).

        The one power rule: the pymunk score, a drive's per-step record and the phase
        summaries of policy switching use it; the compiled kernel computes the same
        expression, in the same order, inline (numba cannot call it).
        """
        v, w = v_measured, omega_measured
        return (
            self.idle_power
            + self.alpha * abs(v)
            + self.speed_power * (v * v)
            + self.beta * abs(w)
            + self.turn_power * (w * w)
        )

    def stopping_distance(self, v: float) -> float:
        """What the chair needs ahead at speed ``v`` to stop: ``v*T + v^2/(2a) + margin``."""
        return v * self.stop_reaction + v * v / (2.0 * self.stop_decel) + self.stop_margin

    @property
    def best_speed(self) -> float:
        """v* = sqrt(P0 / k_v): the speed of least energy per metre (inf without k_v)."""
        if self.speed_power <= 0:
            return math.inf
        return math.sqrt(self.idle_power / self.speed_power)

    @property
    def objectives(self) -> tuple[Objective, ...]:
        """Paper: laps (max), contacts (min), power (min); deployable: laps (max),
        power_per_lap (min)."""
        if self.deployable:
            return (
                Objective("laps", "max", "laps", "goals reached (S->G or G->S legs) in a trial"),
                Objective(
                    "power_per_lap",
                    "min",
                    "units/lap",
                    "trial's sum of P0 + alpha|v| + k_v v^2 + beta|omega| + k_omega omega^2 "
                    "over max(laps, 1)",
                ),
            )
        return (
            Objective("laps", "max", "laps", "goals reached (S->G or G->S legs) + shaping"),
            Objective("contacts", "min", "steps", "control steps in contact with an obstacle"),
            Objective("power", "min", "units", "sum of alpha*|v| + beta*|omega| over the steps"),
        )

    @property
    def constraints(self) -> tuple[Constraint, ...]:
        """``no-goal`` always; ``contacts`` when declared a constraint (always when
        deployable); deployable: also ``stopping``."""
        cons = [Constraint("no-goal", "the chair reached no goal in the trial")]
        if self.contacts_as_constraint or self.deployable:
            cons.append(Constraint("contacts", "the chair touched an obstacle"))
        if self.deployable:
            cons.append(
                Constraint(
                    "stopping",
                    "the chair could not stop (reaction + the envelope's slow-down ramp + "
                    "margin) within the free distance ahead it could see",
                )
            )
        return tuple(cons)


#: The deployable formulation's rules: power P = P0 + 5|v| + k_v v^2 + 5|omega| per step with
#: P0 = 1 and k_v = 25, so that energy per metre, P0/v + alpha + k_v v, is least at
#: v* = sqrt(P0/k_v) = 0.2 m/s: slower chairs are dominated and parking pays P0 for nothing.
#: The stopping rule is the daemon envelope's *slow-down* zone, not only its stop: a chair
#: the rule accepts is one the envelope never needs to slow (else the evolved policies
#: meet an envelope in the chair that brakes them near every block, and they stall there,
#: issue #9 E1). It plans with the envelope's comfort deceleration, 0.5 m/s², reacts in
#: 0.30 s (the envelope's comfort reaction: the command period + the time jerk-limited
#: braking takes to build up, or a dead daemon's 200 ms motor time-out, here with the
#: simulator's 50 ms period) and keeps 0.12 m straight ahead: the envelope's 2 cm
#: inflation, 5 cm margin and 5 cm hysteresis. The footprint is grown by 7 cm (inflation +
#: margin) for it, so that a reading beside the path, which the envelope's swept arc meets
#: as soon as the chair turns a little toward it, counts too.
DEPLOYABLE = ShuttleRules(
    idle_power=1.0,
    speed_power=25.0,
    turn_power=0.0,
    deployable=True,
    contacts_as_constraint=True,
    stop_reaction=0.30,
    stop_decel=0.5,
    stop_margin=0.05,
    stop_inflation=0.07,
)


@dataclass(frozen=True, eq=False)
class TrialBatch:
    """Raw outcome of B trials (one chair each)."""

    laps: IntArray
    """(B,) goals reached."""
    final_distance: FloatArray
    """(B,) distance from the chair's centre to its current target at the end, m."""
    contact_steps: IntArray
    """(B,) steps in contact."""
    power: FloatArray
    """(B,) sum of the step powers (:meth:`ShuttleRules.step_power`) over the steps."""
    stop_steps: IntArray | None = None
    """(B,) steps in which the chair could not have stopped within the free distance ahead
    (:func:`free_ahead`, :meth:`ShuttleRules.stopping_distance`); None: not counted (0)."""

    def __len__(self) -> int:
        return int(self.laps.shape[0])


def objective_values(batch: TrialBatch, rules: ShuttleRules) -> tuple[FloatArray, FloatArray]:
    """(values (B, M), violations (B, C)) in the senses of :attr:`ShuttleRules.objectives`.

    Deployable: laps (an integer count, no shaping), power per lap = the trial's total
    over max(laps, 1) (never averaged over completed legs only: one fast leg then parking
    would win); violations no-goal, contacts and stopping, each graded (the share of
    steps for the last two).
    """
    if rules.deployable:
        return _deployable_values(batch, rules)
    laps = batch.laps.astype(np.float64)
    r1 = rules.goal_reward * laps + 1.0 / (1.0 + batch.final_distance)
    r1 = np.where(batch.laps == 0, r1 - rules.no_goal_penalty, r1)
    values = np.stack(
        [r1 / rules.goal_reward, batch.contact_steps.astype(np.float64), batch.power], axis=1
    )
    d = batch.final_distance
    violations = [np.where(batch.laps == 0, d / (1.0 + d), 0.0)]
    if rules.contacts_as_constraint:
        violations.append(batch.contact_steps.astype(np.float64) / rules.steps)
    return values, np.stack(violations, axis=1)


def _deployable_values(batch: TrialBatch, rules: ShuttleRules) -> tuple[FloatArray, FloatArray]:
    laps = batch.laps.astype(np.float64)
    d = batch.final_distance
    stops = np.zeros(len(batch)) if batch.stop_steps is None else batch.stop_steps
    values = np.stack([laps, batch.power / np.maximum(laps, 1.0)], axis=1)
    violations = np.stack(
        [
            np.where(batch.laps == 0, d / (1.0 + d), 0.0),
            batch.contact_steps.astype(np.float64) / rules.steps,
            np.asarray(stops, dtype=np.float64) / rules.steps,
        ],
        axis=1,
    )
    return values, violations


def worst_bearings(world: World) -> FloatArray:
    """Per laser segment, the bearing of its window nearest straight ahead (rad).

    A segment reports its minimum range but not where in its window the return lies; the
    daemon's envelope therefore assumes every bearing of the window. For a chair moving
    straight ahead the worst of them is the one nearest the heading (the free distance to
    a point at range d > r grows with |bearing|), which is what :func:`free_ahead` uses.
    """
    laser = world.laser
    width = laser.fov / laser.segments
    low = -laser.fov / 2 + width * np.arange(laser.segments)
    high = low + width
    out: FloatArray = np.where((low <= 0) & (high >= 0), 0.0, np.where(high < 0, high, low))
    return out


def free_ahead(segments: FloatArray, world: World, bearings: FloatArray, inflation: float) -> float:
    """Free distance straight ahead of the footprint, worst case over each segment's window.

    For each segment reading d below the laser's range, the obstacle point is taken at d
    along the window's worst bearing (:func:`worst_bearings`) from the laser's mount; the
    circle of the chair's bounding radius grown by ``inflation``, moving along its heading,
    meets it after ``p_x - sqrt(R^2 - p_y^2)`` (0 when the point is already inside and
    ahead of the centre; never, when it is beside or behind). The kernel computes the same
    (compiled) in the same order.
    """
    r = world.chair.footprint.bounding_radius + inflation
    r2 = r * r
    mx, my = world.laser.mount
    full = world.laser.range * 0.999
    free = math.inf
    cos, sin = np.cos(bearings).tolist(), np.sin(bearings).tolist()
    for d, cb, sb in zip(segments.tolist(), cos, sin, strict=True):
        if d >= full:
            continue
        px = mx + d * cb
        py = my + d * sb
        if py * py >= r2:
            continue
        half = math.sqrt(r2 - py * py)
        if px + half <= 0.0:
            continue
        free = min(free, max(px - half, 0.0))
    return free


def cannot_stop(v: float, free: float, rules: ShuttleRules) -> bool:
    """Whether a chair moving at ``v`` could not stop within ``free`` (rules' stopping)."""
    return v > 1e-3 and free < rules.stopping_distance(v)


def ramp(current: float, command: float, rate: float, cap: float, dt: float) -> float:
    """Step 3 of the rules for one velocity component."""
    step = min(max(command - current, -rate * dt), rate * dt)
    return min(max(current + step, -cap), cap)


def policy_spec(world: World, n_hidden: int = 4) -> RNNSpec:
    """The RNN shape for a world: one input per laser segment, outputs at the chair's caps."""
    return RNNSpec(
        n_hidden=n_hidden,
        inputs=default_inputs(world.laser.segments, world.laser.range),
        outputs=default_outputs(world.chair.v_max, world.chair.omega_max),
    )


def chair_limits(world: World) -> ChairLimits:
    """The world's chair limits in the form a Pareto set records them."""
    chair = world.chair
    return ChairLimits(
        v_max=chair.v_max,
        omega_max=chair.omega_max,
        accel_max=chair.accel_max,
        alpha_max=chair.alpha_max,
    )
