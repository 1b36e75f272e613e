"""Writing configurations as commented TOML, atomically."""

from __future__ import annotations

import os
from collections.abc import Mapping

import tomlkit

from .._files import write_text_atomic
from ._tables import SECTIONS, _comment


def _plain(value, name: str):
    """`value` as the Python types tomlkit writes (NumPy scalars and arrays converted), or
    TypeError naming `name`."""
    import numpy as np

    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic) or (isinstance(value, np.ndarray) and value.ndim == 0):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{name}[{k}]") for k, v in enumerate(value)]
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{name}.{k}") for k, v in value.items() if v is not None}
    raise TypeError(f"{name}: cannot write {type(value).__name__} {value!r} as TOML")


def _toml_item(value):
    if isinstance(value, Mapping):
        table = tomlkit.inline_table()
        table.update({k: _toml_item(v) for k, v in value.items()})
        return table
    if isinstance(value, list):
        array = tomlkit.array()
        array.extend(_toml_item(v) for v in value)
        if value and all(isinstance(v, list) for v in value):
            array.multiline(True)  # rows (pegs, walls, a path): one a line
        return array
    return tomlkit.item(value)


def dump_config(config: Mapping, *, comments: bool = True) -> str:
    """A configuration as TOML text; `tomllib.loads` of it gives the configuration back.

    Tables are written in the order robot, friction, gait, controller, simulation, sweep,
    then any others; None values (unset options) are left out. With `comments`, each known
    key carries its unit and meaning, as the models declare them, as a trailing comment.
    """
    document = tomlkit.document()
    tables = {k: v for k, v in config.items() if isinstance(v, Mapping)}
    for key, value in config.items():
        if key not in tables and value is not None:
            document.add(str(key), _toml_item(_plain(value, str(key))))
    order = [s for s in SECTIONS if s in tables] + [s for s in tables if s not in SECTIONS]
    for section in order:
        table = tomlkit.table()
        for key, value in tables[section].items():
            if value is None:
                continue
            item = _toml_item(_plain(value, f"{section}.{key}"))
            note = _comment(section, key, tables[section]) if comments else None
            if note:
                item.comment(note)
            table.add(str(key), item)
        document.add(str(section), table)
    return tomlkit.dumps(document)


def save_config(config: Mapping, path: str | os.PathLike) -> None:
    """Write a configuration to `path` as TOML, atomically."""
    write_text_atomic(path, dump_config(config))
