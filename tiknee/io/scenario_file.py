"""Scenario files: a scenario's frozen dataclasses as JSON, and back.

A scenario file is a JSON object::

    {"tiknee_scenario": "mootanah2014", "settings": {"element_size": 2.0, "model": {"tuned_ligaments": false}}}

``tiknee_scenario`` names the scenario (its registered dataclass); ``settings`` gives any of its
fields, nested dataclasses as nested objects, tuples as lists. Fields left out keep their
defaults, so a file need say only what differs. The file is read as data only: JSON, then each
value checked against the field's type hint (no pickle, no eval, no import of names from the
file), then the dataclasses' own checks. Any mistake is one :class:`ScenarioFileError` naming the
file and the dotted field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from pathlib import Path
from typing import Any, Mapping

FORMAT_KEY = "tiknee_scenario"


class ScenarioFileError(ValueError):
    """A scenario file or settings dict that cannot be read into its dataclass."""


def to_data(obj: Any) -> Any:
    """A dataclass tree as JSON-ready data (dicts, lists, numbers, strings, None)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_data(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_data(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_data(v) for k, v in obj.items()}
    return obj


def scenario_text(name: str, scenario: Any) -> str:
    """The scenario file text of ``scenario`` registered as ``name``."""
    return json.dumps({FORMAT_KEY: name, "settings": to_data(scenario)}, indent=2, sort_keys=True) + "\n"


def from_data(cls: type, data: Any, where: str) -> Any:
    """Build dataclass ``cls`` from JSON-decoded ``data`` (missing fields: defaults)."""
    if not isinstance(data, Mapping):
        raise ScenarioFileError(f"{where}: expected an object of {cls.__name__} fields, got {_kind(data)}")
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ScenarioFileError(f"{where}: unknown field {', '.join(map(repr, unknown))} of {cls.__name__}; "
                                f"its fields are {', '.join(fields)}")
    kw = {k: _value(hints[k], v, f"{where}.{k}") for k, v in data.items()}
    try:
        return cls(**kw)
    except (ValueError, TypeError, KeyError) as exc:
        raise ScenarioFileError(f"{where}: {exc}") from None


def _finite(v: int | float) -> bool:
    try:
        return math.isfinite(float(v))
    except OverflowError:  # an integer too large for a float
        return False


def _kind(v: Any) -> str:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        text = repr(v)
        return f"the number {text if len(text) <= 24 else text[:20] + '...'}"
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(v), type(v).__name__)


def _value(tp: Any, v: Any, where: str) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return from_data(tp, v, where)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _value(arg, v, where)
            except ScenarioFileError as exc:
                errors.append(str(exc))
        raise ScenarioFileError(errors[0] if len(errors) == 1 else f"{where}: {_kind(v)} fits none of {tp}")
    if origin is tuple:
        if not isinstance(v, list):
            raise ScenarioFileError(f"{where}: expected a list, got {_kind(v)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_value(args[0], x, f"{where}[{i}]") for i, x in enumerate(v))
        if len(args) != len(v):
            raise ScenarioFileError(f"{where}: expected a list of {len(args)}, got {len(v)}")
        return tuple(_value(a, x, f"{where}[{i}]") for i, (a, x) in enumerate(zip(args, v)))
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not _finite(v):
            raise ScenarioFileError(f"{where}: expected a finite number, got {_kind(v)}")
        return float(v)
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ScenarioFileError(f"{where}: expected an integer, got {_kind(v)}")
        return v
    if tp is bool:
        if not isinstance(v, bool):
            raise ScenarioFileError(f"{where}: expected true or false, got {_kind(v)}")
        return v
    if tp is str:
        if not isinstance(v, str):
            raise ScenarioFileError(f"{where}: expected a string, got {_kind(v)}")
        return v
    if tp is dict or origin is dict:
        if not isinstance(v, dict):
            raise ScenarioFileError(f"{where}: expected an object, got {_kind(v)}")
        return v
    raise ScenarioFileError(f"{where}: fields of type {tp} cannot be read from a scenario file")


def parse_scenario(text: str, registry: Mapping[str, type], source: str) -> tuple[str, Any]:
    """The (name, dataclass) of a scenario file's text; ``registry`` maps names to classes."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioFileError(f"{source}: not JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    except RecursionError:
        raise ScenarioFileError(f"{source}: nested too deeply to be a scenario file") from None
    if not isinstance(data, dict) or FORMAT_KEY not in data:
        raise ScenarioFileError(f"{source}: expected an object with {FORMAT_KEY!r} (one of {', '.join(registry)}) "
                                "and 'settings'")
    unknown = sorted(set(data) - {FORMAT_KEY, "settings"})
    if unknown:
        raise ScenarioFileError(f"{source}: unknown key {', '.join(map(repr, unknown))}; expected {FORMAT_KEY!r} "
                                "and 'settings'")
    name = data[FORMAT_KEY]
    if not isinstance(name, str) or name not in registry:
        raise ScenarioFileError(f"{source}: {FORMAT_KEY} = {name!r}; expected one of {', '.join(registry)}")
    try:
        return name, from_data(registry[name], data.get("settings", {}), f"{source}: settings")
    except RecursionError:
        raise ScenarioFileError(f"{source}: settings nested too deeply") from None


def read_scenario(path: str | Path, registry: Mapping[str, type]) -> tuple[str, Any]:
    """Read a scenario file (see the module docstring)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise ScenarioFileError(f"{path}: cannot be read ({reason})") from None
    return parse_scenario(text, registry, str(path))
