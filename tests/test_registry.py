"""Every registered scenario: a sound entry, options made from its fields that reach its settings,
its run files named before anything runs, and its mistakes refused naming the option."""

from __future__ import annotations

import dataclasses
import typing

import pytest

from tiknee import registry
from tiknee.cli import build_parser, scenario_from_args
from tiknee.knee.scenario import DAMPING_NAMES

NAMES = list(registry.SCENARIOS)


def test_the_registry_is_sound():
    assert registry.check_registry() == []
    assert set(NAMES) == {"mootanah2014", "passive_flexion", "mesh_sensitivity", "bone_model", "tolerance_effect"}
    for e in registry.ENTRIES:
        for name, values in e.choices.items():
            if name == "damping":
                assert tuple(values) == DAMPING_NAMES, e.name


@pytest.mark.parametrize("name", NAMES)
def test_every_settable_field_has_an_option_with_help_and_reaches_the_settings(name):
    """An option per number, string, boolean and number-tuple field (not a hand-written list):
    giving each its default back reproduces the default, and a changed value reaches the field."""
    entry = registry.SCENARIOS[name]
    cls = entry.cls
    hints = typing.get_type_hints(cls)
    simple = {f.name for f in dataclasses.fields(cls) if f.name != "name" and registry._field_kind(hints[f.name])}
    fields = registry.option_fields(entry)
    assert {f for f, _, _ in fields} == simple and simple
    parser = build_parser(name)
    text = " ".join(parser._subparsers._group_actions[0].choices["run"].format_help().split())
    default = cls()
    argv = ["run", name]
    for field, option, _ in fields:
        assert f"{option} " in text, option
        value = getattr(default, field)
        if value is None:
            continue
        if isinstance(value, bool):  # a flag pair: --field / --no-field
            argv += [option if value else "--no-" + option[2:]]
            continue
        argv += [option, ",".join(f"{v!r}" for v in value) if isinstance(value, tuple) else str(value)]
    assert scenario_from_args(parser.parse_args(argv)) == default
    for field, option, (kind, _) in fields:  # a flag's other value reaches its field
        value = getattr(default, field)
        if kind == "bool":
            flag = "--no-" + option[2:] if value else option
            assert getattr(scenario_from_args(parser.parse_args(["run", name, flag])), field) is (not value), field
    # one changed value per kind reaches its field
    for field, option, (kind, _) in fields:
        value = getattr(default, field)
        if isinstance(value, float) and not isinstance(value, bool):
            changed = scenario_from_args(parser.parse_args(["run", name, option, repr(value * 1.25)]))
            assert getattr(changed, field) == value * 1.25, field
            break


@pytest.mark.parametrize("name", NAMES)
def test_run_files_are_named_before_anything_runs(name, tmp_path):
    """``run_files`` gives the run files, their stored settings and planned states without Taichi."""
    entry = registry.SCENARIOS[name]
    targets = entry.functions.run_files(entry.cls(), tmp_path)
    assert targets and all(t.path.name == "run.h5" and t.path.is_relative_to(tmp_path) for t in targets)
    assert len({t.path for t in targets}) == len(targets)
    assert all(t.planned_states >= 1 and isinstance(t.settings, dict) for t in targets)


@pytest.mark.parametrize("argv, culprit", [
    (["run", "passive_flexion", "--angles", "10,5"], "--angles 10.0,5.0"),
    (["run", "passive_flexion", "--element-size", "0"], "--element-size 0.0"),
    (["run", "mesh_sensitivity", "--sizes", "2,0.1"], "--sizes 0.1"),
    (["run", "mesh_sensitivity", "--sizes", "2,2"], "each size once"),
    (["run", "bone_model", "--element-size", "0"], "--element-size 0.0"),
    (["run", "tolerance_effect", "--tolerances", "1e-3"], "expected two different tolerances"),
    (["run", "tolerance_effect", "--tolerances", "1e-3,1e-3"], "expected two different tolerances"),
    (["run", "tolerance_effect", "--tolerances", "1e-4,1e-3"], "the loose one first"),
    (["run", "tolerance_effect", "--moments", "5"], "first state must be 0"),
])
def test_a_study_refuses_a_bad_value_naming_the_option(argv, culprit):
    from tiknee.cli import UsageError

    with pytest.raises(UsageError, match=None) as exc:
        scenario_from_args(build_parser(argv[1]).parse_args(argv))
    assert culprit in str(exc.value)


def test_none_reaches_an_optional_field_and_the_name_may_follow_options():
    from tiknee.cli import _scenario_name

    sc = scenario_from_args(build_parser().parse_args(["run", "mootanah2014", "--accept-force", "none"]))
    assert sc.accept_force is None
    assert scenario_from_args(build_parser().parse_args(["run", "mootanah2014"])).accept_force == 0.02
    assert _scenario_name(["run", "--quiet", "--out", "x", "bone_model", "--element-size", "2"]) == "bone_model"
    assert _scenario_name(["run", "--out", "passive_flexion"]) == "mootanah2014"  # a value, not the name
    assert _scenario_name(["run", "--out=x", "passive_flexion", "--angles", "0,5"]) == "passive_flexion"
