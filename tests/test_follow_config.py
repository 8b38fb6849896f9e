"""follow.config: defaults documented and round-tripping, clear errors, fuzzed loading."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from follow.config import (
    ConfigError,
    ControlParams,
    FollowConfig,
    GeometryParams,
    LimitParams,
    config_from_dict,
    default_config_toml,
    load_config,
    loads_config,
)

SECTIONS = ("camera", "estimator", "control", "limits", "state")


def test_every_field_is_documented_with_unit_range_and_source():
    for section in SECTIONS:
        cls = type(getattr(FollowConfig(), section))
        for f in dataclasses.fields(cls):
            meta = f.metadata
            assert meta["doc"] and meta["source"], f"{section}.{f.name}"
            if isinstance(f.default, (int, float)) and not isinstance(f.default, bool):
                assert meta["lo"] is not None and meta["hi"] is not None, f"{section}.{f.name}"
                assert meta["unit"], f"{section}.{f.name}"


def test_printed_defaults_load_back_to_the_defaults():
    text = default_config_toml()
    assert "hfov_deg = 70.0" in text and "max_yaw_rate_degs = 45.0" in text
    assert loads_config(text) == FollowConfig()


def test_non_default_configuration_round_trips_through_toml():
    cfg = FollowConfig(camera=GeometryParams(hfov_rad=math.radians(90.0), mount="fixed"),
                       control=ControlParams(follow_distance_m=12.5, lateral_feedforward=False))
    assert loads_config(default_config_toml(cfg)) == cfg


def test_degrees_in_the_file_become_radians():
    cfg = loads_config("[limits]\nmax_yaw_rate_degs = 90\n[camera]\nfixed_pitch_deg = -45\n")
    assert cfg.limits.max_yaw_rate_rads == pytest.approx(math.pi / 2)
    assert cfg.camera.fixed_pitch_rad == pytest.approx(-math.pi / 4)


def test_partial_file_keeps_the_other_defaults(tmp_path):
    path = tmp_path / "follow.toml"
    path.write_text("[control]\nfollow_distance_m = 10\n")
    cfg = load_config(path)
    assert cfg.control.follow_distance_m == 10.0 and isinstance(cfg.control.follow_distance_m, float)
    assert cfg.control.follow_height_m == ControlParams().follow_height_m
    assert load_config(None) == FollowConfig()


@pytest.mark.parametrize(
    "text, message",
    [
        ("[camra]\nhfov_deg = 60\n", r"\[camra\]: unknown section"),
        ("[camera]\nhfov = 60\n", r"\[camera\] hfov: unknown key"),
        ("[camera]\nhfov_rad = 1.0\n", "did you mean 'hfov_deg'"),
        ("[camera]\nhfov_deg = 'wide'\n", r"\[camera\] hfov_deg: expected a number"),
        ("[camera]\nhfov_deg = 300\n", r"outside the range \[5, 170\]"),
        ("[camera]\nmount = 'glued'\n", "not one of 'gimbal', 'fixed'"),
        ("[camera]\ngimbal_stabilised = 1\n", "expected true or false"),
        ("[state]\nconfirm_frames = 2.5\n", "expected an integer"),
        ("[state]\nconfirm_frames = true\n", "expected an integer"),
        ("[estimator]\naccel_std_mps2 = nan\n", "finite"),
        ("[limits]\nmin_height_m = 40\n", "must be below max_height_m"),
        ("[control]\nfollow_height_m = 50\n", "outside \\[limits\\]"),
        ("camera = 3\n", r"\[camera\] must be a table"),
        ("[camera\n", "not valid TOML"),
    ],
)
def test_bad_configuration_names_section_and_key(text, message):
    with pytest.raises(ConfigError, match=message):
        loads_config(text)


def test_unreadable_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bin.toml"
    bad.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match="UTF-8"):
        load_config(bad)


def test_dataclasses_are_frozen_and_validate_on_construction():
    with pytest.raises(dataclasses.FrozenInstanceError):
        LimitParams().max_radius_m = 5.0  # type: ignore[misc]
    with pytest.raises(ConfigError, match="max_horizontal_speed_mps"):
        LimitParams(max_horizontal_speed_mps=-1.0)


def _known_keys():
    out = {}
    text = default_config_toml()
    section = None
    for line in text.splitlines():
        if line.startswith("["):
            section = line.strip("[]")
            out[section] = []
        elif "=" in line and not line.startswith("#"):
            out[section].append(line.split("=")[0].strip())
    return out


KNOWN = _known_keys()
values = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=10), st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)
section_tables = st.sampled_from(SECTIONS).flatmap(
    lambda s: st.tuples(
        st.just(s),
        st.dictionaries(st.one_of(st.sampled_from(KNOWN[s]), st.text(max_size=8), st.integers()),
                        values, max_size=6),
    )
)
documents = st.one_of(
    st.lists(section_tables, max_size=5).map(dict),
    st.dictionaries(st.one_of(st.text(max_size=8), st.integers()), values, max_size=3),
    values,
)


@given(documents)
@settings(max_examples=400, deadline=None, derandomize=True)
def test_fuzzed_documents_give_a_config_or_a_config_error(doc):
    try:
        cfg = config_from_dict(doc)
    except ConfigError as exc:
        assert str(exc)
    else:
        assert isinstance(cfg, FollowConfig)


@given(st.text(max_size=200))
@settings(max_examples=200, deadline=None, derandomize=True)
def test_fuzzed_text_gives_a_config_or_a_config_error(text):
    try:
        loads_config(text)
    except ConfigError:
        pass
