"""Scenario files: every registered scenario round-trips through JSON, a file need give only
what differs, and a malformed file is one ScenarioFileError naming the file and the field."""

from __future__ import annotations

import dataclasses
import json

import pytest

from tiknee.geometry.knee import KneeGeometry
from tiknee.io.scenario_file import ScenarioFileError, from_data, parse_scenario, read_scenario, scenario_text
from tiknee.knee.materials import KneeMaterials
from tiknee.knee.scenario import KneeModelSettings, SweepScenario
from tiknee.registry import classes

SCENARIOS = classes()


def _changed() -> SweepScenario:
    """A scenario with a field changed at every level (tuple, nested dataclasses, a dict, None)."""
    geometry = KneeGeometry()
    lateral = dataclasses.replace(geometry.lateral, plateau_a=16.5)
    moduli = {k: dict(v) for k, v in KneeMaterials().ligament_moduli.items()}
    moduli["mcl"][15.0] = 12.5
    return SweepScenario(moments_nm=(0.0, 2.5, -2.5), element_size=2.0, accept_force=None,
                         model=KneeModelSettings(materials=KneeMaterials(cartilage_E=30.0, ligament_moduli=moduli),
                                                 tuned_ligaments=False, dt_target_factor=None),
                         geometry=dataclasses.replace(geometry, lateral=lateral))


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_registered_scenario_round_trips(name):
    default = SCENARIOS[name]()
    assert parse_scenario(scenario_text(name, default), SCENARIOS, "f") == (name, default)


def test_a_changed_scenario_round_trips_and_so_does_the_run_file_copy():
    sc = _changed()
    assert parse_scenario(scenario_text("mootanah2014", sc), SCENARIOS, "f")[1] == sc
    stored = json.loads(json.dumps(sc.as_dict()))  # what a run file keeps (JSON: string keys)
    assert from_data(SweepScenario, stored, "run") == sc


def test_a_file_gives_only_what_differs(tmp_path):
    path = tmp_path / "s.json"
    path.write_text('{"tiknee_scenario": "mootanah2014", "settings": {"element_size": 2, '
                    '"model": {"materials": {"cartilage_E": 30}}}}')
    name, sc = read_scenario(path, SCENARIOS)
    assert sc == SweepScenario(element_size=2.0, model=KneeModelSettings(materials=KneeMaterials(cartilage_E=30.0)))
    assert isinstance(sc.element_size, float)


@pytest.mark.parametrize("text, message", [
    ("{", r"s\.json: not JSON \(.* line 1 column 2\)"),
    ("[1, 2]", "expected an object with 'tiknee_scenario'"),
    ('{"tiknee_scenario": "gait"}', "tiknee_scenario = 'gait'; expected one of mootanah2014"),
    ('{"tiknee_scenario": "mootanah2014", "extra": 1}', "unknown key 'extra'"),
    ('{"tiknee_scenario": "mootanah2014", "settings": {"elment_size": 1}}',
     r"settings: unknown field 'elment_size' of SweepScenario; its fields are name, axial_n"),
    ('{"tiknee_scenario": "mootanah2014", "settings": {"element_size": "fine"}}',
     r"settings\.element_size: expected a finite number, got a string"),
    ('{"tiknee_scenario": "mootanah2014", "settings": {"element_size": true}}',
     r"settings\.element_size: expected a finite number, got a boolean"),
    ('{"tiknee_scenario": "mootanah2014", "settings": {"element_size": 0}}',
     r"settings: SweepScenario\.element_size = 0\.0: expected 0\.2\.\.20 mm"),
    ('{"tiknee_scenario": "mootanah2014", "settings": {"moments_nm": [0, "a"]}}',
     r"settings\.moments_nm\[1\]: expected a finite number"),
    ('{"tiknee_scenario": "mootanah2014", "settings": {"model": {"rigid_bones": "yes"}}}',
     r"settings\.model\.rigid_bones: expected true or false, got a string"),
    ('{"tiknee_scenario": "mootanah2014", "settings": {"model": {"materials": {"ligament_moduli": {"mcl": 3}}}}}',
     r"settings\.model\.materials: KneeMaterials\.ligament_moduli"),
    ('{"tiknee_scenario": "mootanah2014", "settings": {"stall_steps": 2.5}}',
     r"settings\.stall_steps: expected an integer, got the number 2\.5"),
    ('{"tiknee_scenario": "mootanah2014", "settings": {"geometry": {"lateral": 3}}}',
     r"settings\.geometry\.lateral: expected an object of Compartment fields, got the number 3"),
])
def test_a_malformed_file_is_one_error_naming_the_field(tmp_path, text, message):
    path = tmp_path / "s.json"
    path.write_text(text)
    with pytest.raises(ScenarioFileError, match=message) as info:
        read_scenario(path, SCENARIOS)
    assert "\n" not in str(info.value)


def test_an_unreadable_file_is_one_error(tmp_path):
    with pytest.raises(ScenarioFileError, match=r"missing\.json: cannot be read \(No such file"):
        read_scenario(tmp_path / "missing.json", SCENARIOS)
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ScenarioFileError, match="bin.json: cannot be read"):
        read_scenario(tmp_path / "bin.json", SCENARIOS)


def test_the_command_line_names_every_registered_scenario():
    from tiknee.cli import build_parser

    parser = build_parser()
    run = next(a for a in parser._actions if a.dest == "command").choices["run"]
    assert tuple(next(a for a in run._actions if a.dest == "scenario").choices) == tuple(SCENARIOS)
