"""Simulator configuration: the shipped YAML documents every key, the loader rejects bad ones by name."""

from __future__ import annotations

import copy
import dataclasses
import re

import pytest

from usv_docking.sim import config as C
from usv_docking.sim.config import SimConfigError

pytestmark = pytest.mark.py38

BOAT_YAML = C.default_config_path("sim_boat.yaml")
WORLD_YAML = C.default_config_path("sim_world.yaml")
LEAF = re.compile(r"^(\s*)([a-z_0-9]+):\s*(\S.*?)\s*#\s*\[([^\]]+)\](.*)$")


@pytest.fixture()
def boat():
    return C.read_yaml(BOAT_YAML)


@pytest.fixture()
def world():
    return C.read_yaml(WORLD_YAML)


def test_shipped_files_load():
    b = C.load_boat_config()
    w = C.load_world_config()
    assert b.hull.mass == 18.0 and b.camera.width == 848 and b.vio.rate_hz == 200.0
    assert w.wind.mean_speed == 3.36  # paper: average wind of the trials
    assert w.dock.distance == (3.0, 8.0)


@pytest.mark.parametrize("path,top", [(BOAT_YAML, C.BoatConfig), (WORLD_YAML, C.WorldConfig)])
def test_every_parameter_line_states_its_unit_and_a_source(path, top):
    """Each `key: value` line carries `# [unit] source`, the unit the loader declares for it."""
    section = None
    seen = set()
    sections = {f.name: C._SECTION_TYPES[(top, f.name)] for f in dataclasses.fields(top)}
    for line in open(path):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        m = re.match(r"^([a-z_]+):\s*$", line)
        if m:
            section = m.group(1)
            continue
        leaf = LEAF.match(line)
        assert leaf, "no '# [unit] source' comment on: %r" % line
        key, unit, rest = leaf.group(2), leaf.group(4), leaf.group(5)
        declared = {f.name: f.metadata["unit"] for f in dataclasses.fields(sections[section])}
        assert declared[key] == unit, "%s.%s: YAML says [%s], loader declares [%s]" % (section, key, unit, declared[key])
        assert rest.strip() or key in ("mount_roll", "mount_yaw"), "%s.%s: no source given" % (section, key)
        seen.add((section, key))
    expected = {(s, f.name) for s, cls in sections.items() for f in dataclasses.fields(cls)}
    assert seen == expected


def test_missing_key_is_named(boat):
    del boat["hull"]["mass"]
    with pytest.raises(SimConfigError, match=r"sim_boat\.hull\.mass: missing key \[kg\]"):
        C.boat_config_from_dict(boat)


def test_missing_section_is_named(world):
    del world["wind"]
    with pytest.raises(SimConfigError, match=r"sim_world\.wind: missing section"):
        C.world_config_from_dict(world)


def test_unknown_key_is_rejected_with_a_suggestion(boat):
    boat["hull"]["mas"] = 18.0
    with pytest.raises(SimConfigError, match=r"hull\.mas: unknown key \(did you mean 'mass'\?\)"):
        C.boat_config_from_dict(boat)


@pytest.mark.parametrize("section,key,value,message", [
    ("hull", "mass", "heavy", r"hull\.mass: expected a number"),
    ("hull", "mass", True, r"hull\.mass: expected a number"),
    ("hull", "mass", -1.0, r"hull\.mass: -1.0 \[kg\] must be > 0"),
    ("hull", "damping_sway_linear", float("nan"), r"damping_sway_linear: must be finite"),
    ("camera", "width", 848.5, r"camera\.width: expected an integer"),
    ("camera", "distortion", [0.0, 0.0], r"camera\.distortion: expected a list of 4"),
    ("contact", "enabled", "yes", r"contact\.enabled: expected true or false"),
    ("thrusters", "pwm_neutral", 1950.0, r"need pwm_min < pwm_neutral < pwm_max"),
    ("thrusters", "thrust_expo", 1.2, r"thrusters\.thrust_expo: 1\.2 \[-\] must be <= 1"),
    ("thrusters", "thrust_expo", -0.1, r"thrusters\.thrust_expo: -0\.1 \[-\] must be >= 0"),
    ("vio", "schedule", [{"kind": "glitch", "time": 1.0}], r"schedule\[0\]\.kind: must be one of"),
    ("vio", "schedule", [{"kind": "nan", "time": 1.0}], r"schedule\[0\]\.duration: missing key"),
    ("vio", "schedule", [{"kind": "jump", "time": 1.0, "dz": 1.0}], r"schedule\[0\]: unknown key"),
])
def test_bad_boat_values_are_rejected_by_name(boat, section, key, value, message):
    boat = copy.deepcopy(boat)
    boat[section][key] = value
    with pytest.raises(SimConfigError, match=message):
        C.boat_config_from_dict(boat)


def test_bad_world_range_is_rejected(world):
    world["dock"]["distance"] = [8.0, 3.0]
    with pytest.raises(SimConfigError, match=r"dock\.distance: min 8 > max 3"):
        C.world_config_from_dict(world)
    world["dock"]["distance"] = [3.0]
    with pytest.raises(SimConfigError, match=r"dock\.distance: expected \[min, max\]"):
        C.world_config_from_dict(world)


def test_files_that_cannot_be_read_raise_the_package_error(tmp_path):
    with pytest.raises(SimConfigError, match="cannot read"):
        C.load_boat_config(str(tmp_path / "absent.yaml"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("hull: [1, 2\n")
    with pytest.raises(SimConfigError, match="not valid YAML"):
        C.load_boat_config(str(bad))
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(SimConfigError, match="mapping at the top level"):
        C.load_world_config(str(listy))


def test_shipped_thrust_curve_is_linear(boat):
    # The simulator docking was tuned on is linear in PWM; a curve comes from a plant variation.
    assert C.boat_config_from_dict(boat).thrusters.thrust_expo == 0.0
    del boat["thrusters"]["thrust_expo"]
    with pytest.raises(SimConfigError, match=r"thrusters\.thrust_expo: missing key \[-\]"):
        C.boat_config_from_dict(boat)


def test_config_to_dict_round_trips_and_check_parameter_validates_like_the_loader():
    b = C.load_boat_config()
    w = C.load_world_config()
    assert C.boat_config_from_dict(C.config_to_dict(b)) == b
    assert C.world_config_from_dict(C.config_to_dict(w)) == w
    assert C.check_parameter(C.ThrusterParams, "thrust_expo", 1, "x") == 1.0
    with pytest.raises(SimConfigError, match=r"here: 2\.0 \[-\] must be <= 1"):
        C.check_parameter(C.ThrusterParams, "thrust_expo", 2.0, "here")
    with pytest.raises(SimConfigError, match="no parameter"):
        C.check_parameter(C.ThrusterParams, "expo", 0.5, "here")


def test_valid_schedule_is_kept(boat):
    boat["vio"]["schedule"] = [{"kind": "jump", "time": 2, "dx": 0.5}, {"kind": "dropout", "time": 1, "duration": 0.5}]
    cfg = C.boat_config_from_dict(boat)
    assert cfg.vio.schedule == ({"kind": "jump", "time": 2.0, "dx": 0.5},
                                {"kind": "dropout", "time": 1.0, "duration": 0.5})
