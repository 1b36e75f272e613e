"""Reading TOML configurations and merging them over the defaults."""

from __future__ import annotations

import copy
import os
import tomllib
from collections.abc import Mapping

from ._tables import (
    _ENVIRONMENT,
    _FAMILIES,
    ConfigError,
    _defaults,
    _model_defaults,
    _models,
    default_config,
)
from ._validation import validate


def read_toml(path: str | os.PathLike) -> dict:
    """A TOML file's tables, as `tomllib` reads them: the one reader of every configuration,
    the commands' own tables (`[optimise]`, `[fit]`) included.

    **Raises:** `ConfigError` beginning with the file's name for a missing, unreadable or
    malformed file.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as file:
            return tomllib.load(file)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except OSError as error:
        raise ConfigError(f"{path}: cannot read the configuration: {error.strerror}") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not valid TOML: the file is not UTF-8 text") from None


def split_table(raw: Mapping, section: str, path: str | None = None) -> tuple[dict, dict]:
    """`(the other tables, raw[section])`: a command's own table (`[optimise]`, `[fit]`)
    taken out of a configuration before the rest is merged and validated.

    **Raises:** `ConfigError` if `raw[section]` is present and not a table.
    """
    rest = {k: v for k, v in raw.items() if k != section}
    table = raw.get(section, {})
    if not isinstance(table, Mapping):
        prefix = f"{path}: " if path else ""
        raise ConfigError(f"{prefix}[{section}] must be a table", section)
    return rest, dict(table)


def load_config(path: str | os.PathLike, *, defaults: Mapping | None = None) -> dict:
    """Read a TOML configuration, merge it over `defaults` (`default_config()` unless given)
    and validate it.

    **Returns:** the merged configuration.

    **Raises:** `ConfigError` for an unreadable or malformed file or an invalid configuration,
    the message beginning with the file's name.
    """
    path = os.fspath(path)
    raw = read_toml(path)
    try:
        return validate(merge(default_config() if defaults is None else defaults, raw))
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}", error.key) from None


def merge(defaults: Mapping, overrides: Mapping) -> dict:
    """`overrides` merged table by table over `defaults`.

    A table whose `model` (friction) or `type` (gait, controller) differs from the default's
    is merged over that model's own defaults instead, so that keys of the default model do
    not leak into it. An `[environment]` table that `defaults` lacks is merged over the
    defaults of `jaxsnake.Environment` (a level plane, no obstacles).
    """
    merged = copy.deepcopy(dict(defaults))
    for section, table in overrides.items():
        if section == "environment" and isinstance(table, Mapping) and section not in merged:
            # An [environment] table starts from the defaults of `jaxsnake.Environment`.
            merged[section] = _defaults(_ENVIRONMENT)
        if not isinstance(table, Mapping) or not isinstance(merged.get(section), Mapping):
            merged[section] = copy.deepcopy(table)
            continue
        base = merged[section]
        if section in _FAMILIES:
            tag = _FAMILIES[section][0]
            kind = table.get(tag, base.get(tag))
            if kind != base.get(tag):
                models = _models(section)
                # A kind that is not a string (a list, a table) is left for `validate` to name.
                known = isinstance(kind, str) and kind in models
                defaults = _model_defaults(section, kind) if known else {}
                base = {tag: kind, **defaults}
        merged[section] = {**base, **copy.deepcopy(dict(table))}
        if section == "environment":  # in the order of the schema, as `dump_config` writes it
            order = {p.key: k for k, p in enumerate(_ENVIRONMENT)}
            merged[section] = dict(
                sorted(merged[section].items(), key=lambda item: order.get(item[0], len(order)))
            )
    return merged
