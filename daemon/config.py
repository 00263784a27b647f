"""The daemon's configuration file: strict pydantic models, every default documented.

``paretochair run --config FILE`` reads one YAML file (:func:`load_config`); the
clinician's limits are a separate file it names (:mod:`paretochair.daemon.limits`),
and the config may not exceed them (:func:`paretochair.daemon.limits.check_config`).
Every key, its default and its unit is documented in ``systemd/paretochair.example.yaml``,
which a test loads, and in the field docstrings below (the same text). Unknown keys are
refused; every error names the file and the key path.

Angles are written in degrees in the file (keys ending in ``_deg``) and used in radians
(the properties without the suffix), as in the world files.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import Field, model_validator

from ..drivers.bus import BusConfig
from ..drivers.secoc import AuthConfig
from ..policies.schema import StrictModel, validate_document
from .errors import ConfigError
from .zenoh_config import ZenohSettings

#: The config file format this code reads.
CONFIG_VERSION: Literal[1] = 1

Positive = Annotated[float, Field(gt=0.0)]
NonNegative = Annotated[float, Field(ge=0.0)]


class CircleFootprint(StrictModel):
    """A round chair outline centred on the drive axle's midpoint."""

    radius: Positive
    """Radius, m."""


class RectangleFootprint(StrictModel):
    """A rectangular chair outline centred on the drive axle's midpoint."""

    length: Positive
    """Extent along the heading, m."""
    width: Positive
    """Extent across the heading, m."""


class Footprint(StrictModel):
    """The chair's outline, exactly one of ``circle`` or ``rectangle``."""

    circle: CircleFootprint | None = None
    """A round outline."""
    rectangle: RectangleFootprint | None = None
    """A rectangular outline."""

    @model_validator(mode="after")
    def _one_shape(self) -> Footprint:
        if (self.circle is None) == (self.rectangle is None):
            raise ValueError("give exactly one of circle or rectangle")
        return self

    @property
    def bounding_radius(self) -> float:
        """Radius of the smallest circle about the axle's midpoint that holds the outline."""
        if self.circle is not None:
            return self.circle.radius
        rect = self.rectangle
        if rect is None:  # excluded by the validator
            raise ConfigError("footprint has no shape")
        return math.hypot(rect.length / 2, rect.width / 2)


class LaserSettings(StrictModel):
    """The range sensor as the daemon sees it: segments of a planar field of view."""

    range: Positive = 4.0
    """Maximum range, m; a free segment reports this."""
    fov_deg: Annotated[float, Field(gt=0.0, le=360.0)] = 180.0
    """Field of view, degrees, centred on the heading."""
    segments: Annotated[int, Field(ge=1, le=32)] = 5
    """Number of segments; segment 0 is the rightmost (clockwise-most)."""
    mount: tuple[float, float] = (0.2, 0.0)
    """Laser origin in the chair frame, m (x forward, y left)."""

    @property
    def fov(self) -> float:
        """Field of view, rad."""
        return math.radians(self.fov_deg)


class ChairSettings(StrictModel):
    """The chair itself: outline, sensor, and what its motor controller does."""

    footprint: Footprint = Footprint(circle=CircleFootprint(radius=0.3))
    """Outline used for every proximity check."""
    laser: LaserSettings = LaserSettings()
    """The range sensor."""
    v_max: Positive = 0.6
    """Forward speed the motor controller allows, m/s (a set must be evolved for it)."""
    omega_max_deg: Positive = 45.0
    """Turn rate the motor controller allows, deg/s."""
    accel_max: Positive = 0.5
    """The motor controller's own linear acceleration limit while driving, m/s²
    (it applies to slowing down as well)."""
    alpha_max_deg: Positive = 90.0
    """The motor controller's own angular acceleration limit, deg/s²."""
    hold_decel: Positive = 2.0
    """Deceleration of the motor controller's hold ramp (``drive_enable = 0``, or no
    valid command for ``command_timeout``), m/s²."""
    hold_alpha_decel_deg: Positive = 180.0
    """Angular deceleration of the hold ramp, deg/s²."""
    command_timeout: Positive = 0.2
    """The motor controller ramps down after this long without a valid command, s."""

    @property
    def omega_max(self) -> float:
        """Turn-rate limit, rad/s."""
        return math.radians(self.omega_max_deg)

    @property
    def alpha_max(self) -> float:
        """Angular acceleration limit, rad/s²."""
        return math.radians(self.alpha_max_deg)

    @property
    def hold_alpha_decel(self) -> float:
        """Angular deceleration of the hold ramp, rad/s²."""
        return math.radians(self.hold_alpha_decel_deg)


class ZoneSettings(StrictModel):
    """Slow-down and stop zones from the range segments (see :mod:`.zones`)."""

    margin: NonNegative = 0.05
    """Clearance kept between the footprint and an obstacle when stopped, m."""
    hysteresis: NonNegative = 0.05
    """A zone stop ends only when the free distance exceeds ``margin`` by this much, m."""
    comfort_decel: Positive = 0.5
    """Deceleration the slow-down zone plans with (at most the chair's ``accel_max``), m/s²."""
    inflation: NonNegative = 0.02
    """The footprint is grown by this much for obstacle checks, m."""
    bearing_step_deg: Annotated[float, Field(gt=0.0, le=10.0)] = 2.0
    """A segment's window is sampled at least this finely for its worst-case bearing, deg."""
    path_step: Annotated[float, Field(gt=0.0, le=0.1)] = 0.02
    """Resolution of the swept-path check (travel of the footprint's fastest point), m."""
    lookahead: Positive = 1.2
    """Longest stretch of path checked ahead, m (beyond the longest stopping distance)."""
    odometry_error: Annotated[float, Field(ge=0.0, le=1.0)] = 0.1
    """Share of the distance driven since a reading added to its ageing, for odometry error."""
    memory_path: NonNegative = 1.5
    """What leaves the field of view at its edges stays remembered beside the chair, moved
    with the odometry, until the chair has driven this far, m (0: no memory)."""


class RetraceSettings(StrictModel):
    """The retrace buffer: the area the footprint swept over its last metres."""

    length: Positive = 3.0
    """Path length kept, m."""
    spacing: Annotated[float, Field(gt=0.0, le=0.2)] = 0.05
    """A footprint is kept every this many metres of path (or degrees/10 of turning), m."""
    tolerance: NonNegative = 0.02
    """A point this close outside the kept footprints still counts as inside, m."""


class MismatchSettings(StrictModel):
    """Commanded versus measured speed."""

    runaway_tolerance: Positive = 0.1
    """Measured |v| above the expected speed by more than this is a runaway, m/s."""
    runaway_omega_tolerance: Positive = 0.3
    """Measured |ω| above the expected turn rate by more than this is a runaway, rad/s."""
    runaway_time: Positive = 0.2
    """... for this long, s."""
    stall_tolerance: Positive = 0.15
    """Measured |v| below the expected speed by more than this is a stall or slip, m/s."""
    stall_time: Positive = 1.0
    """... for this long, s."""


class BatterySettings(StrictModel):
    """Battery rules."""

    low_percent: Annotated[int, Field(ge=0, le=100)] = 20
    """At or below this charge the caps are reduced, %."""
    low_factor: Annotated[float, Field(gt=0.0, le=1.0)] = 0.5
    """Factor on every speed and turn cap while the battery is low or its frame is stale."""


class EnvelopeSettings(StrictModel):
    """The safety envelope (policy-independent; see :mod:`paretochair.daemon.envelope`)."""

    v_max: Positive = 0.6
    """Forward speed cap, m/s (at most the clinician's limit)."""
    v_reverse_max: Positive = 0.3
    """Reverse speed cap inside the retrace buffer, m/s."""
    omega_max_deg: Positive = 45.0
    """Turn-rate cap, deg/s."""
    accel: Positive = 0.5
    """Linear acceleration limit of commands, m/s²."""
    jerk: Positive = 2.0
    """Linear jerk limit of commands, m/s³."""
    alpha_deg: Positive = 90.0
    """Angular acceleration limit of commands, deg/s²."""
    angular_jerk_deg: Positive = 720.0
    """Angular jerk limit of commands, deg/s³."""
    tip_max: Positive = 0.8
    """Largest |v·ω| (centripetal acceleration) allowed, m/s², against tipping."""
    blind_v_max: Positive = 0.15
    """Speed cap of motion the sensors cannot see (reversing, tail swing) outside the
    retrace buffer; such motion comes only from the joystick in manual mode, m/s."""
    blind_omega_max: Positive = 0.3
    """Turn-rate cap of such blind motion, rad/s."""
    stale_periods: Annotated[int, Field(ge=1, le=10)] = 3
    """An input is stale after this many of its DBC periods without a trusted frame ..."""
    stale_margin: NonNegative = 0.010
    """... plus this margin, s."""
    policy_dwell: NonNegative = 2.0
    """Shortest time between two changes of the active policy, s."""
    zones: ZoneSettings = ZoneSettings()
    """Slow-down and stop zones."""
    retrace: RetraceSettings = RetraceSettings()
    """The retrace buffer."""
    mismatch: MismatchSettings = MismatchSettings()
    """Speed mismatch (runaway, stall)."""
    battery: BatterySettings = BatterySettings()
    """Battery rules."""

    @property
    def omega_max(self) -> float:
        """Turn-rate cap, rad/s."""
        return math.radians(self.omega_max_deg)

    @property
    def alpha(self) -> float:
        """Angular acceleration limit, rad/s²."""
        return math.radians(self.alpha_deg)

    @property
    def angular_jerk(self) -> float:
        """Angular jerk limit, rad/s³."""
        return math.radians(self.angular_jerk_deg)


class Preset(StrictModel):
    """A named preference the profile button cycles through."""

    name: Annotated[str, Field(min_length=1, max_length=32)]
    """Shown in the status and the audit log."""
    target: dict[str, Annotated[float, Field(ge=0.0, le=1.0)]] = Field(min_length=1)
    """Objective name -> target in [0, 1] (1 = best), for every objective of the set."""


ModeName = Literal["standby", "manual", "shared", "autonomous"]


class ModeSettings(StrictModel):
    """Modes, authority and the chair's buttons."""

    start: Literal["manual", "standby"] = "manual"
    """Mode at start-up (authority is raised only at the chair)."""
    shared_k: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    """Shared control: the policy may change the user's turn rate by at most
    k·ω_cap·|v_j|/v_max (0: not at all; 1: up to the whole cap at full speed)."""
    dead_band: Annotated[float, Field(ge=0.0, le=50.0)] = 5.0
    """Joystick deflection treated as neutral, % of full scale (at least the clinician's)."""
    profile_hold: Positive = 1.0
    """Holding the profile button this long at standstill cycles the mode, s; a shorter
    press cycles the presets."""
    resume_neutral: NonNegative = 0.5
    """After a stop other than a proximity zone, the stick must be neutral this long
    before driving resumes, s."""
    presets: tuple[Preset, ...] = (
        Preset(name="careful", target={"laps": 0.0, "power_per_lap": 1.0}),
        Preset(name="fast", target={"laps": 1.0, "power_per_lap": 0.0}),
        Preset(name="balanced", target={"laps": 0.5, "power_per_lap": 0.5}),
    )
    """Preferences the profile button cycles through; the first is in force at start."""


class EStopSettings(StrictModel):
    """The e-stop latch and its reset on the chair."""

    reset_delay: NonNegative = 0.1
    """A reset counts only if it starts at least this long after the release, s."""
    reset_min_hold: Positive = 0.2
    """... is held at least this long, s ..."""
    reset_max_hold: Positive = 5.0
    """... and at most this long; a longer hold is ``reset_stuck``, s."""

    @model_validator(mode="after")
    def _ordered(self) -> EStopSettings:
        if self.reset_max_hold <= self.reset_min_hold:
            raise ValueError("reset_max_hold must exceed reset_min_hold")
        return self


class LoopSettings(StrictModel):
    """The control loop's timing."""

    deadline: Annotated[float, Field(gt=0.0, le=0.02)] = 0.005
    """A command sent later than this after its tick's due time counts as a deadline
    miss, s."""


class RecorderSettings(StrictModel):
    """The tick recorder (see :mod:`paretochair.daemon.recorder`)."""

    enabled: bool = False
    """Record every tick's inputs and decisions."""
    path: str = "ticks.pcrec"
    """File name, relative to ``state_dir`` unless absolute."""
    max_bytes: Annotated[int, Field(ge=1_000_000)] = 200_000_000
    """Recording stops (with a fault) when the file would grow beyond this, bytes."""


class AuditSettings(StrictModel):
    """The audit log (see :mod:`paretochair.daemon.audit`): one JSON line per event."""

    path: str = "audit.jsonl"
    """File name: relative to ``$LOGS_DIRECTORY`` when systemd sets it (``LogsDirectory=``,
    ``/var/log/paretochair``), else to ``state_dir``, unless absolute."""
    max_bytes: Annotated[int, Field(ge=1024)] = 4 * 1024 * 1024
    """Rotate before a file would grow beyond this, bytes."""
    backups: Annotated[int, Field(ge=0, le=100)] = 5
    """Rotated files kept (``audit.jsonl.1`` ... ``.N``; 0: none)."""


class DaemonConfig(StrictModel):
    """The whole configuration file."""

    version: Literal[1] = CONFIG_VERSION
    """Format version."""
    chair_id: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")] = "chair-1"
    """This chair's name in the Zenoh key space."""
    limits: str
    """The clinician's limits file (absolute, or relative to this file)."""
    pareto_set: str | None = None
    """The Pareto set file (absolute, or relative to this file); none: manual only."""
    set_key: str | None = None
    """HMAC key file: the set must then be signed with it."""
    selector: Literal["nearest", "asf", "robust"] = "nearest"
    """The preference selection rule (paper §4.4: nearest)."""
    state_dir: str = "/var/lib/paretochair"
    """Where the e-stop latch and the tick recording live (systemd's StateDirectory=)."""
    bus: BusConfig = BusConfig()
    """The CAN bus (python-can interface and channel)."""
    auth: AuthConfig | None = None
    """The authenticated profile (SecOC-like, AES-CMAC) for the e-stop, reset and command
    frames: the daemon's key files (relative to this file) and its persisted trip counter
    (in ``state_dir`` unless absolute); none: E2E protection only."""
    chair: ChairSettings = ChairSettings()
    """The chair's outline, sensor and motor controller."""
    envelope: EnvelopeSettings = EnvelopeSettings()
    """The safety envelope."""
    modes: ModeSettings = ModeSettings()
    """Modes and buttons."""
    estop: EStopSettings = EStopSettings()
    """The e-stop latch."""
    loop: LoopSettings = LoopSettings()
    """Loop timing."""
    recorder: RecorderSettings = RecorderSettings()
    """Tick recorder."""
    audit: AuditSettings = AuditSettings()
    """The audit log."""
    zenoh: ZenohSettings = ZenohSettings()
    """The Zenoh session serving the remote contract (:mod:`.zenoh_config`): loopback
    only by default; beyond loopback only with TLS, authentication and an ACL."""


class LoadedConfig:
    """A validated config and the file it came from (paths resolved against it)."""

    def __init__(self, config: DaemonConfig, source: Path | None) -> None:
        """Hold ``config`` read from ``source`` (None: built in code)."""
        self.config = config
        self.source = source

    def path(self, name: str) -> Path:
        """``name`` as an absolute path: relative names are relative to the config file."""
        p = Path(name)
        if p.is_absolute() or self.source is None:
            return p
        return self.source.parent / p

    @property
    def state_dir(self) -> Path:
        """The state directory."""
        return self.path(self.config.state_dir)

    def audit_path(self, environ: Mapping[str, str] | None = None) -> Path:
        """The audit log's file (see :attr:`AuditSettings.path`).

        Args:
            environ: Where ``LOGS_DIRECTORY`` is read (default :data:`os.environ`).
        """
        name = Path(self.config.audit.path)
        if name.is_absolute():
            return name
        env = os.environ if environ is None else environ
        # systemd joins several LogsDirectory= entries with ":"; ours is the first
        logs = env.get("LOGS_DIRECTORY", "").split(":")[0]
        return (Path(logs) if logs else self.state_dir) / name


def parse_config(document: object, source: str) -> DaemonConfig:
    """Validate a parsed config document.

    Raises:
        ConfigError: naming ``source`` and the key path.
    """
    return validate_document(DaemonConfig, document, source, ConfigError)


def load_config(path: str | Path, **overrides: Any) -> LoadedConfig:
    """Read and validate the config file at ``path``.

    Args:
        path: The YAML file.
        overrides: Top-level keys replaced before validation (the command line's
            ``--chair-id`` and the like), validated like the file's own.

    Raises:
        ConfigError: the file cannot be read, is not YAML, or does not validate (the
            message names the file and the key path).
    """
    p = Path(path)
    document = read_yaml(p, ConfigError)
    if overrides:
        if not isinstance(document, dict):
            raise ConfigError(f"{p}: the config must be a mapping of settings")
        document = {**document, **overrides}
    return LoadedConfig(parse_config(document, str(p)), p.resolve())


def read_yaml(path: Path, error: type[Exception]) -> object:
    """Parse a YAML file, any failure as ``error`` naming the file."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"{path}: cannot read: {err}") from err
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise error(f"{path}: not valid YAML: {err}") from err
