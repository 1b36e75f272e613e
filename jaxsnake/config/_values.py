"""The checks of a table's keys and values against the schema (`_tables`)."""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping

from ._tables import (
    _FAMILIES,
    _ROW_WIDTHS,
    FLOAT,
    FLOATS,
    INT,
    REQUIRED,
    STR,
    TABLE,
    ConfigError,
    _model_parameters,
    _models,
    _parameters_of,
)


def suggest(word: str, choices) -> str:
    """`"; did you mean 'x'?"` for the closest of `choices` to `word`, or `""`."""
    close = difflib.get_close_matches(str(word), list(choices), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def _describe(value) -> str:
    kind = {
        bool: "a boolean",
        str: "a string",
        list: "a list",
        dict: "a table",
        int: "an integer",
        float: "a number",
    }.get(type(value), type(value).__name__)
    return f"{value!r} ({kind})"


def check_value(name: str, value, kind: str):
    """`value` checked to be of `kind` (`"number"`, finite; `"integer"`; `"string"`;
    `"list of numbers"`; `"table"`; a list of rows of numbers, `PEGS`, `WALLS` or `POINTS`)
    and converted (int → float for numbers), or `ConfigError` naming the key `name`."""
    is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == FLOAT:
        if not is_number:
            raise ConfigError(f"{name} must be a number, got {_describe(value)}", name)
        if not math.isfinite(value):
            raise ConfigError(f"{name} must be finite, got {value!r}", name)
        return float(value)
    if kind == INT:
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(f"{name} must be an integer, got {_describe(value)}", name)
        return value
    if kind == STR:
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {_describe(value)}", name)
        return value
    if kind == FLOATS:
        if not isinstance(value, list) or not value:
            raise ConfigError(
                f"{name} must be a non-empty list of numbers, got {_describe(value)}", name
            )
        return [check_value(f"{name}[{k}]", v, FLOAT) for k, v in enumerate(value)]
    if kind in _ROW_WIDTHS:
        return _check_rows(name, value, kind)
    if kind == TABLE:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{name} must be a table, got {_describe(value)}", name)
        return dict(value)
    raise AssertionError(kind)


def _check_rows(name: str, value, kind: str) -> list[list[float]]:
    """A list of rows of `_ROW_WIDTHS[kind]` finite numbers each (`[[x, y, radius], ...]`),
    converted to floats; an empty list is allowed (no obstacles)."""
    width = _ROW_WIDTHS[kind]
    row = kind.split(" ", 2)[-1].rsplit(" ", 1)[0]  # "[x, y, radius]"
    if not isinstance(value, list):
        raise ConfigError(f"{name} must be a {kind}, got {_describe(value)}", name)
    checked = []
    for k, entry in enumerate(value):
        if not isinstance(entry, list) or len(entry) != width:
            raise ConfigError(
                f"{name}[{k}] must be a row {row} of {width} numbers, got {_describe(entry)}",
                f"{name}[{k}]",
            )
        checked.append([check_value(f"{name}[{k}][{j}]", v, FLOAT) for j, v in enumerate(entry)])
    return checked


def _keys_of(section: str, table: Mapping) -> dict[str, str]:
    """The allowed keys of a table (for typed tables, of its model), checking the model."""
    if section not in _FAMILIES:
        return {p.key: p.kind for p in _parameters_of(section)}
    tag = _FAMILIES[section][0]
    models = _models(section)
    name = f"{section}.{tag}"
    if tag not in table:
        raise ConfigError(f"{name} is missing; one of {', '.join(map(repr, models))}", name)
    kind = table[tag]
    if not isinstance(kind, str):
        raise ConfigError(f"{name} must be a string, got {_describe(kind)}", name)
    if kind not in models:
        raise ConfigError(
            f"{name} must be one of {', '.join(map(repr, models))}, got {kind!r}"
            + suggest(kind, models),
            name,
        )
    return {tag: STR, **{p.key: p.kind for p in _model_parameters(section, models[kind])}}


def _check_table(section: str, table) -> dict:
    if not isinstance(table, Mapping):
        raise ConfigError(f"[{section}] must be a table, got {_describe(table)}", section)
    keys = _keys_of(section, table)
    checked = {}
    for key, value in table.items():
        name = f"{section}.{key}"
        if key not in keys:
            where = section
            if section in _FAMILIES:
                tag = _FAMILIES[section][0]
                where = f"{section} {tag} {table[tag]!r}"
                others = [
                    name
                    for name, cls in _models(section).items()
                    if key in (p.key for p in _model_parameters(section, cls))
                ]
                if others:
                    raise ConfigError(
                        f"{name} is not a parameter of {where} (it belongs to "
                        f"{' or '.join(map(repr, others))}); its keys are {', '.join(keys)}",
                        name,
                    )
            raise ConfigError(
                f"{name}: unknown key{suggest(key, keys)} (the keys of [{where}] are "
                f"{', '.join(keys)})",
                name,
            )
        checked[key] = check_value(name, value, keys[key])
    if section in _FAMILIES:
        tag = _FAMILIES[section][0]
        parameters = _model_parameters(section, _models(section)[checked[tag]])
        for key in (p.key for p in parameters if p.default is REQUIRED):
            if key not in checked:
                name = f"{section}.{key}"
                raise ConfigError(f"{name} is required by {section} {tag} {checked[tag]!r}", name)
    return checked
