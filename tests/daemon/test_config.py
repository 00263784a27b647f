"""The daemon's config and the clinician's limits: strict files, clear errors, no excess."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from paretochair.daemon.config import DaemonConfig, load_config
from paretochair.daemon.errors import ConfigError
from paretochair.daemon.limits import LimitsError, check_config, load_limits
from paretochair.daemon.timing import check_stopping, derive_timing
from paretochair.drivers.codec import Codec

from .ticks import config, limits

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "systemd" / "paretochair.example.yaml"
EXAMPLE_LIMITS = ROOT / "systemd" / "limits.example.yaml"


def test_the_example_config_loads_and_documents_every_default():
    loaded = load_config(EXAMPLE)
    assert loaded.config == DaemonConfig(limits="limits.example.yaml")
    assert loaded.path(loaded.config.limits) == EXAMPLE_LIMITS
    check_config(loaded.config, load_limits(EXAMPLE_LIMITS), str(EXAMPLE))


def keys(model_type: type, prefix: str = "") -> set[str]:
    out = set()
    for name, field in model_type.model_fields.items():  # type: ignore[attr-defined]
        out.add(prefix + name)
        sub = field.annotation
        if isinstance(sub, type) and hasattr(sub, "model_fields") and name != "bus":
            out |= keys(sub, f"{prefix}{name}.")
    return out


def test_the_example_names_every_key_of_the_schema():
    doc = yaml.safe_load(EXAMPLE.read_text())

    def flat(d: dict, prefix: str = "") -> set[str]:
        out = set()
        for k, v in d.items():
            out.add(prefix + k)
            if isinstance(v, dict) and k not in ("bus", "footprint", "target"):
                out |= flat(v, f"{prefix}{k}.")
        return out

    missing = keys(DaemonConfig) - flat(doc)
    missing = {k for k in missing if not k.startswith("chair.footprint.")}
    assert not missing, f"keys missing from {EXAMPLE.name}: {sorted(missing)}"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"envelope": {"v_maxx": 1}}, "envelope.v_maxx: unknown key"),
        # the side memory is never forgotten by time (issue #9 E1): its time limit is gone
        ({"envelope": {"zones": {"memory_age": 30}}}, "envelope.zones.memory_age: unknown key"),
        ({"envelope": {"v_max": "fast"}}, "envelope.v_max: Input should be a valid number"),
        ({"envelope": {"zones": {"margin": -1}}}, "envelope.zones.margin: Input should be greater"),
        ({"modes": {"start": "autonomous"}}, "modes.start: Input should be 'manual' or 'standby'"),
        ({"chair": {"footprint": {}}}, "chair.footprint: give exactly one"),
        ({"chair_id": "a/b"}, "chair_id: String should match pattern"),
        ({"bus": {"interface": "nosuch"}}, "bus.interface: unknown interface"),
        ({"estop": {"reset_min_hold": 6.0}}, "estop: reset_max_hold must exceed"),
    ],
)
def test_a_bad_config_names_the_file_and_the_key(tmp_path, change, message):
    doc = {"version": 1, "limits": "limits.yaml", **change}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert f"{path}: {message}" in str(info.value)


def test_unreadable_and_non_yaml_configs_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")
    path = tmp_path / "broken.yaml"
    path.write_text("envelope: [unclosed")
    with pytest.raises(ConfigError, match=re.escape("broken.yaml: not valid YAML")):
        load_config(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("v_max: 0.6", "v_reverse_max: Field required"),
        (
            "v_max: 0.6\nv_reverse_max: 0.3\nomega_max_deg: 45\naccel_max: 0.5\njerk_max: 2\n"
            "alpha_max_deg: 90\nbrakes: 1",
            "brakes: unknown key",
        ),
        (
            "v_max: -1\nv_reverse_max: 0.3\nomega_max_deg: 45\naccel_max: 0.5\njerk_max: 2\n"
            "alpha_max_deg: 90",
            "v_max: Input should be greater than 0",
        ),
    ],
)
def test_a_bad_limits_file_names_the_file_and_the_key(tmp_path, text, message):
    path = tmp_path / "limits.yaml"
    path.write_text(text)
    with pytest.raises(LimitsError) as info:
        load_limits(path)
    assert f"{path}: {message}" in str(info.value)


@pytest.mark.safety("SR-LIMITS-01")
def test_a_config_that_asks_for_more_than_the_limits_is_refused_listing_every_excess():
    cfg = config(v_max=0.6, jerk=3.0)
    with pytest.raises(LimitsError) as info:
        check_config(cfg, limits(v_max=0.5), "cfg.yaml")
    text = str(info.value)
    assert "envelope.v_max 0.6 m/s > limit 0.5 m/s" in text
    assert "envelope.jerk 3 m/s³ > limit 2 m/s³" in text
    small_band = DaemonConfig.model_validate_json('{"limits": "l", "modes": {"dead_band": 2.0}}')
    with pytest.raises(LimitsError, match=re.escape("modes.dead_band 2 % < limit 5 %")):
        check_config(small_band, limits(), "cfg.yaml")


@pytest.mark.safety("SR-CONFIG-01")
def test_a_speed_the_hold_ramp_cannot_stop_in_time_is_refused():
    timing = derive_timing(Codec(), config())
    check_stopping(config(), timing, "cfg.yaml")  # 0.6 m/s at 2.0 m/s² fits
    with pytest.raises(ConfigError, match=r"envelope.v_max 0.65 m/s cannot be stopped"):
        check_stopping(config(v_max=0.65), timing, "cfg.yaml")
    slow = DaemonConfig.model_validate_json('{"limits": "l", "chair": {"hold_decel": 1.0}}')
    with pytest.raises(ConfigError, match=re.escape("at most 0.320 m/s")):
        check_stopping(slow, derive_timing(Codec(), slow), "cfg.yaml")
    with pytest.raises(
        ConfigError, match=re.escape("comfort_decel 0.6 m/s² exceeds chair.accel_max")
    ):
        check_stopping(config(zones__comfort_decel=0.6), timing, "cfg.yaml")


def test_stale_limits_come_from_the_dbc_periods():
    t = derive_timing(Codec(), config())
    assert t.command == pytest.approx(0.02)
    assert t.joystick == pytest.approx(0.04)
    assert t.estop == pytest.approx(0.07)
    assert t.ranges == pytest.approx(0.16)
    assert t.odometry == pytest.approx(0.07)
