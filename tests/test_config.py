from __future__ import annotations

import math
import re

import pytest

from rta_sdk import ConfigError
from rta_sdk._cli import main
from rta_sdk._config import (
    RtaConfig,
    config_from_dict,
    config_from_mapping,
    config_from_toml,
    default_config_text,
    to_toml,
)


def test_default_config_text_is_the_default() -> None:
    assert config_from_toml(default_config_text()) == RtaConfig()


def test_resolved_toml_round_trips() -> None:
    cfg = config_from_mapping({"strategy": "greedy-simplex", "reward": {"a3": 0.25}})
    assert config_from_toml(to_toml(cfg.to_dict())) == cfg


def test_unknown_key_names_path_and_allowed() -> None:
    with pytest.raises(ConfigError) as ei:
        config_from_mapping({"reward": {"a4": 1.0}})
    (p,) = ei.value.problems
    assert p.startswith("reward.a4: unknown key; allowed names: ['a1', 'a2', 'a3', 'max_switches']")


@pytest.mark.parametrize(("data", "hint"), [
    ({"switching": {"warmup": 1.0}}, "switching.warmup: unknown key; allowed names: "),
    ({"envelope": {"checks": ["rsss"]}}, "envelope.checks[0]: 'rsss' is not allowed"),
    ({"envelope": {"return_rule": "clearhold"}}, "envelope.return_rule: 'clearhold'"),
    ({"strategy": "dynamic-simplx"}, "strategy: 'dynamic-simplx' is not allowed"),
])
def test_a_near_miss_gets_a_did_you_mean(data: dict, hint: str) -> None:
    with pytest.raises(ConfigError) as ei:
        config_from_mapping(data)
    (p,) = ei.value.problems
    assert p.startswith(hint)
    close = {"warmup": "warmup_s", "rsss": "rss", "clearhold": "clear-hold",
             "dynamic-simplx": "dynamic-simplex"}
    miss = next(k for k in close if repr(k) in p or f".{k}:" in p)
    assert p.endswith(f"; did you mean {close[miss]!r}?"), p


def test_no_did_you_mean_without_a_close_name() -> None:
    with pytest.raises(ConfigError) as ei:
        config_from_mapping({"reward": {"a4": 1.0}, "strategy": "fancy"})
    assert all("did you mean" not in p for p in ei.value.problems), ei.value.problems


def test_bad_literal_lists_allowed_values() -> None:
    with pytest.raises(ConfigError) as ei:
        config_from_mapping({"strategy": "fancy"})
    assert "strategy: 'fancy' is not allowed; allowed values: ['dynamic-simplex'" in str(ei.value)


def test_every_problem_reported_at_once() -> None:
    with pytest.raises(ConfigError) as ei:
        config_from_mapping({"reward": {"a1": "x"}, "planning": {"budget_ms": True}, "nope": 1})
    probs = ei.value.problems
    assert len(probs) == 3
    assert any(p.startswith("planning.budget_ms: expected a number") for p in probs)


def test_cross_field_rules() -> None:
    with pytest.raises(ConfigError) as ei:
        config_from_dict(
            {
                "controllers": [{"id": "a", "role": "safety"}, {"id": "a", "role": "performant"}],
                "planning": {"budget_ms": 0.0},
                "switching": {"forbid": [{"feature": "colour", "values": [1.0]}]},
            }
        )
    text = str(ei.value)
    assert "controllers: duplicate ids" in text
    assert "the last controller must have role 'safety'" in text
    assert "planning.budget_ms: must be in (0, 60000], got 0.0" in text
    assert "switching.forbid[0].feature: 'colour' is not in the schema" in text


def test_three_controller_ladder_is_valid() -> None:
    cfg = config_from_mapping({
            "controllers": [
                {"id": "lbc", "role": "performant"},
                {"id": "cautious", "role": "intermediate"},
                {"id": "stop", "role": "safety"},
            ]
        }
    )
    assert [c.id for c in cfg.controllers] == ["lbc", "cautious", "stop"]


def test_nan_rejected() -> None:
    with pytest.raises(ConfigError, match=r"reward\.a1: expected a finite number"):
        config_from_mapping({"reward": {"a1": math.nan}})


def test_cli_config_check_ok_and_bad(tmp_path, capsys) -> None:
    good = tmp_path / "good.toml"
    good.write_text('strategy = "simplex"\n')
    assert main(["config", "check", str(good)]) == 0
    out = capsys.readouterr().out
    assert 'strategy = "simplex"' in out
    bad = tmp_path / "bad.toml"
    bad.write_text('strategy = "x"\n[reward]\nb = 1\n')
    assert main(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "2 problem(s)" in err and "reward.b: unknown key" in err and "Traceback" not in err
    missing = tmp_path / "missing.toml"
    assert main(["config", "check", str(missing)]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_cli_config_default(capsys) -> None:
    assert main(["config", "default"]) == 0
    assert config_from_toml(capsys.readouterr().out) == RtaConfig()


def test_ranges_are_declared_once_and_name_the_key_path() -> None:
    """A range lives in its field's metadata; the message names the key path, the range and
    the value, for every kind of bound (>, >=, an interval, an optional key)."""
    cases = {
        ("planning", "budget_ms"): (0.0, r"planning.budget_ms: must be in \(0, 60000\], got 0.0"),
        ("planning", "max_depth"): (0, r"planning.max_depth: must be in \[1, 1024\], got 0"),
        ("planning", "gamma"): (1.5, r"planning.gamma: must be in \(0, 1\], got 1.5"),
        ("events", "redecide_s"): (-1.0, r"events.redecide_s: must be in \(0, 3600\], got -1.0"),
        ("limits", "plugin_call_ms"): (1e9, r"limits.plugin_call_ms: must be in \(0, 60000\]"),
    }
    for (table, key), (value, msg) in cases.items():
        with pytest.raises(ConfigError, match=msg):
            config_from_mapping({table: {key: value}})
    with pytest.raises(ConfigError, match=r"envelope.rss.brake_max_mps2: must be in \[0.5, 15\]"):
        config_from_mapping({"envelope": {"rss": {"brake_max_mps2": 40.0}}})
    with pytest.raises(ConfigError, match=r"route\[1\].length_m: must be > 0, got -5"):
        config_from_mapping({"route": [{"length_m": 10.0, "features": {}},
                                       {"length_m": -5.0, "features": {}}]})
    # an optional key left out is fine
    assert config_from_mapping({"events": {}}).events.redecide_s == 10.0


@pytest.mark.parametrize(
    ("over", "key"),
    [
        ({"monitors": {"inputs": [{"name": "cam", "max_age_ms": 1e308}]}},
         "monitors.inputs[0].max_age_ms"),
        ({"monitors": {"sample_max_age_ms": 1e308}}, "monitors.sample_max_age_ms"),
        ({"switching": {"startup_hold_s": 1e300}}, "switching.startup_hold_s"),
        ({"switching": {"forward_speed_cap_mps": 1e300}}, "switching.forward_speed_cap_mps"),
        ({"switching": {"handover_speed_mps": 1e300}}, "switching.handover_speed_mps"),
        ({"planning": {"max_iterations": 2**63 - 1}}, "planning.max_iterations"),
        ({"planning": {"horizon_scenes": 10**9}}, "planning.horizon_scenes"),
        ({"planning": {"budget_ms": 1e12}}, "planning.budget_ms"),
        ({"controllers": [{"id": "p", "role": "performant", "max_speed_mps": 1e300},
                          {"id": "s", "role": "safety"}]}, "controllers[0].max_speed_mps"),
        ({"reward": {"a1": 0.0, "a2": 0.0, "a3": 0.0}}, "reward.a2"),
        ({"limits": {"max_time_jump_s": 1e300}}, "limits.max_time_jump_s"),
    ],
)
def test_configuration_that_switches_a_protection_off_is_refused(over: dict, key: str) -> None:
    """Issue 30 item 6: values that turn freshness, the speed caps, the start-up hold, the
    planner's budget or the reward's collision term off (each loaded without error before)."""
    with pytest.raises(ConfigError, match=re.escape(key) + r": must be "):
        config_from_mapping(over)


def test_a_config_built_in_code_gets_the_same_checks() -> None:
    import dataclasses

    from rta_sdk import Arbiter, validate_config
    from rta_sdk._config import PlanningConfig

    good = RtaConfig()
    assert validate_config(good) is good
    nan = dataclasses.replace(good, planning=PlanningConfig(budget_ms=float("nan")))
    with pytest.raises(ConfigError, match=r"planning\.budget_ms: expected a finite number"):
        validate_config(nan)
    bad = dataclasses.replace(good, planning=PlanningConfig(max_depth=0, slice_ms=-1.0))
    with pytest.raises(ConfigError) as ei:
        validate_config(bad)
    # every range problem at once, with its path, as a parsed config's would be
    assert "planning.max_depth: must be in [1, 1024], got 0" in str(ei.value)
    assert "planning.slice_ms: must be in (0, 60000], got -1.0" in str(ei.value)
    with pytest.raises(ConfigError, match=r"planning\.max_depth: must be in \[1, 1024\]"):
        Arbiter(bad)  # the arbiter refuses it at construction, never mid-drive
    wrong_type = dataclasses.replace(good, strategy=3)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="strategy: expected a string, got 3"):
        validate_config(wrong_type)
    with pytest.raises(ConfigError, match="config: expected an RtaConfig, got dict"):
        validate_config({})  # type: ignore[arg-type]
