"""The registry of scenarios ``tiknee run NAME`` starts, and the command-line options made from
their dataclass fields.

Each scenario is a frozen dataclass of settings (checked when made, JSON round-trip through
:mod:`tiknee.io.scenario_file`) and a module with three functions:

- ``run_files(settings, out)``: the run files it writes under ``out`` (:class:`RunTarget`), so
  the command line can check ``--resume`` and ``--overwrite`` before anything is built;
- ``run_scenario(settings, out, *, resume, progress, metadata[, jobs])``: solve (or resume) them,
  raising the solver's error after the states finished before a failure are written; a scenario
  whose states branch takes ``jobs``, the processes that solve its branches side by side
  (:mod:`tiknee.branches`; ``tiknee run --jobs``);
- ``summarise(settings, out)``: the scenario's own tables and figures from its run files (no
  Taichi; the run files' reports are ``tiknee report``'s).

The options of ``tiknee run NAME`` are made from the dataclass's own fields (numbers, strings,
booleans, tuples of numbers; ``--field-name``, help from the class docstring's attribute list),
so a new field is a new option without a parser to edit. Nested settings (the knee model, the
geometry, the materials) are set through ``--scenario-file``; :data:`SHORTCUTS` adds the few
choices of nested fields a user reaches for most.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple


class RunTarget(NamedTuple):
    """A run file a scenario writes: its path, the settings stored in it (what ``--resume``
    compares), its number of planned states and, where the scenario can run its branches side by
    side, the state each state starts from (-1: the reference; empty where not given)."""

    path: Path
    settings: dict
    planned_states: int
    parents: tuple[int, ...] = ()


@dataclass(frozen=True)
class Shortcut:
    """A command-line choice that sets a nested field: ``flag`` CHOICE sets ``path`` (dotted, from
    the scenario) to ``values[CHOICE]``; with one value and the choice "", a flag without argument."""

    flag: str
    path: str
    values: dict
    help: str


@dataclass(frozen=True)
class ScenarioEntry:
    """One registered scenario: its settings class and module (``package.module:Class``), a line
    of description, option names that differ from ``--field-name`` and the choices of string fields."""

    name: str
    settings: str
    module: str
    summary: str
    options: dict = field(default_factory=dict)
    choices: dict = field(default_factory=dict)
    shortcuts: tuple = ()

    @property
    def cls(self) -> type:
        mod, name = self.settings.split(":")
        return getattr(importlib.import_module(mod), name)

    @property
    def functions(self):
        return importlib.import_module(self.module)


_DAMPING = ("kinetic", "adaptive")  # tiknee.knee.scenario.DAMPING_NAMES, checked by a test
_KNEE_SHORTCUTS = (
    Shortcut("--bones", "model.rigid_bones", {"rigid": True, "deformable": False},
             "tibia and fibula as rigid bodies or as deformable T4 bone"),
    Shortcut("--untuned-ligaments", "model.tuned_ligaments", {"": False},
             "keep Table 4's 0 N m ligament moduli at every moment (default: moduli tuned per moment, as in the "
             "paper)"),
    Shortcut("--horns", "model.horns_slide", {"slide": True, "fixed": False},
             "meniscal horns slide along the tibial axis or are fully fixed to the tibia"),
)
SHORTCUTS = {"mootanah2014": _KNEE_SHORTCUTS}
"""Shortcut options per scenario (nested fields; everything else nested is a scenario file's)."""

ENTRIES = (
    ScenarioEntry("mootanah2014", "tiknee.knee.scenario:SweepScenario", "tiknee.knee.sweep",
                  "the main job: 374 N, then 0 to 15 N m varus and valgus (Mootanah et al. 2014, Table 5)",
                  options={"moments_nm": "--moments"}, choices={"damping": _DAMPING}, shortcuts=_KNEE_SHORTCUTS),
    ScenarioEntry("passive_flexion", "tiknee.studies.passive_flexion:PassiveFlexionScenario",
                  "tiknee.studies.passive_flexion",
                  "passive flexion 0 to 65 degrees under a small axial load: kinematics, compartment and "
                  "ligament forces", options={"angles_deg": "--angles"}, choices={"damping": _DAMPING}),
    ScenarioEntry("mesh_sensitivity", "tiknee.studies.mesh_sensitivity:MeshSensitivityStudy",
                  "tiknee.studies.mesh_sensitivity",
                  "peak pressure against the element size (Table 1 style), one sweep per size",
                  options={"moments_nm": "--moments"}),
    ScenarioEntry("bone_model", "tiknee.studies.bone_model:BoneModelStudy", "tiknee.studies.bone_model",
                  "rigid against deformable bones (Table 2 style), one sweep each",
                  options={"moments_nm": "--moments"}),
    ScenarioEntry("tolerance_effect", "tiknee.studies.tolerance_effect:ToleranceStudy",
                  "tiknee.studies.tolerance_effect",
                  "what a tighter equilibrium tolerance changes in forces and peak pressures",
                  options={"moments_nm": "--moments"}),
)
SCENARIOS = {e.name: e for e in ENTRIES}
DEFAULT = "mootanah2014"


def finished(path: Path, planned: int) -> bool:
    """Whether the run file at ``path`` has all its ``planned`` states (a study's resume skips it
    without building its model)."""
    from .io import RunFile, RunFileError

    if not Path(path).exists():
        return False
    try:
        with RunFile(path) as run:
            return run.n_states >= planned
    except RunFileError:
        return False


def classes() -> dict[str, type]:
    """Scenario name -> settings dataclass (what scenario files may name)."""
    return {e.name: e.cls for e in ENTRIES}


def name_of(settings) -> str:
    """The registered name of a settings object."""
    return next(e.name for e in ENTRIES if isinstance(settings, e.cls))


# -- options from dataclass fields -------------------------------------------------------------------
def field_docs(cls: type) -> dict[str, str]:
    """The first sentence of each field's entry in the class docstring's attribute list
    (``name : text``, or ``a, b : text`` for several)."""
    doc = inspect.getdoc(cls) or ""
    out, names, text = {}, None, []

    def flush():
        if names:
            words = " ".join(" ".join(text).split())
            words = re.sub(r":\w+:`~?([\w.]+)`", lambda m: m.group(1).rsplit(".", 1)[-1], words)
            words = words.replace("``", "")
            first = re.split(r"(?<=[a-z0-9)\"])\. ", words, maxsplit=1)[0].rstrip(".")
            for n in names:
                out[n] = first

    for line in doc.splitlines():
        m = re.match(r"^([a-z_][a-z0-9_]*(?:, [a-z_][a-z0-9_]*)*) : (.*)$", line)
        if m:
            flush()
            names, text = [n.strip() for n in m.group(1).split(",")], [m.group(2)]
        elif names and line.startswith("    "):
            text.append(line.strip())
        else:
            flush()
            names, text = None, []
    flush()
    return out


def _numbers(kind: type):
    """argparse type: comma-separated numbers (each finite)."""
    def parse(text: str) -> tuple:
        items = [t.strip() for t in text.split(",")]
        if not text.strip() or any(not t for t in items):
            raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated numbers, e.g. 0,5,10,-5,-10")
        out = []
        for t in items:
            try:
                out.append(kind(t))
            except ValueError:
                raise argparse.ArgumentTypeError(f"{text!r}: {t!r} is not a number; expected comma-separated "
                                                 "numbers, e.g. 0,5,10,-5,-10") from None
        return tuple(out)
    parse.__name__ = "numbers"
    return parse


NONE = type("NoneGiven", (), {"__repr__": lambda self: "None"})()
"""What an option of an optional field parses ``none`` to (argparse's None means: not given)."""


def _optional(conv):
    def parse(text: str):
        return NONE if text.strip().lower() == "none" else conv(text)
    parse.__name__ = getattr(conv, "__name__", "value")
    parse.optional = True
    return parse


def _field_kind(tp: Any) -> tuple[str, Any] | None:
    """(kind, converter) of a field type the command line can set, else None."""
    optional = False
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) != 1:
            return None
        tp, optional = args[0], True
    conv = None
    if tp is bool:
        return ("bool", None) if not optional else None
    if tp in (int, float, str):
        conv = tp
    elif typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis and args[0] in (int, float):
            conv = _numbers(args[0])
    if conv is None:
        return None
    return ("value", _optional(conv) if optional else conv)


def _shown(v) -> str:
    if isinstance(v, tuple):
        if len(v) > 8:
            return f"{len(v)} values, {','.join(f'{x:g}' for x in v[:3])},...,{v[-1]:g}"
        return ",".join(f"{x:g}" for x in v)
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def option_fields(entry: ScenarioEntry) -> list[tuple[str, str, tuple]]:
    """(field, option, (kind, converter)) of every field of the entry's class the command line sets."""
    cls = entry.cls
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.name == "name" or not f.init:
            continue
        kind = _field_kind(hints[f.name])
        if kind is not None:
            out.append((f.name, entry.options.get(f.name, "--" + f.name.replace("_", "-")), kind))
    return out


def add_options(parser: argparse.ArgumentParser, entry: ScenarioEntry) -> None:
    """The options of ``entry``'s fields and shortcuts (each default None: keep the base's value)."""
    base = entry.cls()
    docs = field_docs(entry.cls)
    group = parser.add_argument_group(f"{entry.name} settings (any other setting: --scenario-file)")
    for name, option, (kind, conv) in option_fields(entry):
        default = getattr(base, name)
        text = docs.get(name, name.replace("_", " ")).replace("%", "%%")  # argparse formats help with %
        dest = "field_" + name
        if kind == "bool":
            group.add_argument(option, dest=dest, action=argparse.BooleanOptionalAction, default=None,
                               help=f"{text} (default: {'yes' if default else 'no'})")
            continue
        extra = {"choices": entry.choices[name]} if name in entry.choices else {}
        metavar = None if extra else "LIST" if getattr(conv, "__name__", "") == "numbers" else "VALUE"
        optional = " or none" if getattr(conv, "optional", False) else ""
        group.add_argument(option, dest=dest, type=conv, default=None, metavar=metavar,
                           help=f"{text} (default: {_shown(default)}{optional})", **extra)
    for sc in entry.shortcuts:
        current = get_path(base, sc.path)
        dest = "shortcut_" + sc.flag.lstrip("-").replace("-", "_")
        if list(sc.values) == [""]:
            group.add_argument(sc.flag, dest=dest, action="store_true", help=sc.help)
        else:
            shown = next((k for k, v in sc.values.items() if v == current), _shown(current))
            group.add_argument(sc.flag, dest=dest, choices=tuple(sc.values), default=None,
                               help=f"{sc.help} (default: {shown})")


def get_path(obj, path: str):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def replace_path(obj, path: str, value):
    head, _, rest = path.partition(".")
    if not rest:
        return dataclasses.replace(obj, **{head: value})
    return dataclasses.replace(obj, **{head: replace_path(getattr(obj, head), rest, value)})


def apply_options(args: argparse.Namespace, entry: ScenarioEntry, base):
    """``base`` with the options given on the command line put over it. A value the scenario
    refuses raises ValueError, its message naming the option instead of the field."""
    kw = {}
    for name, option, _ in option_fields(entry):
        v = getattr(args, "field_" + name, None)
        if v is not None:
            kw[name] = None if v is NONE else v
    nested = []
    for sc in entry.shortcuts:
        v = getattr(args, "shortcut_" + sc.flag.lstrip("-").replace("-", "_"), None)
        if v is True:
            nested.append((sc.path, sc.values[""]))
        elif v not in (None, False):
            nested.append((sc.path, sc.values[v]))
    try:
        out = base
        for path, value in nested:
            out = replace_path(out, path, value)
        return dataclasses.replace(out, **kw) if kw else out
    except ValueError as exc:
        message = str(exc)
        cls = entry.cls.__name__
        for name, option, _ in option_fields(entry):
            message = message.replace(f"{cls}.{name} = ", f"{option} ")
        raise ValueError(message) from None


def check_registry() -> list[str]:
    """What is wrong with the registry (empty when sound): every class a dataclass with defaults
    and ``as_dict``, every module with the three functions, every option unique."""
    problems = []
    for e in ENTRIES:
        cls, mod = e.cls, e.functions
        if not dataclasses.is_dataclass(cls):
            problems.append(f"{e.name}: {cls} is not a dataclass")
            continue
        try:
            base = cls()
        except Exception as exc:  # noqa: BLE001 - reported, not raised
            problems.append(f"{e.name}: {cls.__name__}() fails: {exc}")
            continue
        for fn in ("run_files", "run_scenario", "summarise"):
            if not callable(getattr(mod, fn, None)):
                problems.append(f"{e.name}: {e.module} has no {fn}()")
        if not callable(getattr(base, "as_dict", None)):
            problems.append(f"{e.name}: {cls.__name__} has no as_dict()")
        options = [o for _, o, _ in option_fields(e)] + [s.flag for s in e.shortcuts]
        if len(set(options)) != len(options):
            problems.append(f"{e.name}: options {options} repeat")
        for name, values in e.choices.items():
            if getattr(base, name) not in values:
                problems.append(f"{e.name}: default {name} {getattr(base, name)!r} not among {values}")
    return problems
