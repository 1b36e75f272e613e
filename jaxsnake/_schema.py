"""What a model's parameters mean: names, units, kinds and configuration defaults.

Every friction law, gait and controller (and `SnakeRobot`) describes its own parameters
in its class body, so that adding a model is done where the model is defined:

```python
class ViscousFriction(AbstractFriction):
    config_name: ClassVar[str] = "viscous"
    config_parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("ct", "N s/m", "tangential viscous coefficient", default=1.0),
        Parameter("cn", "N s/m", "normal viscous coefficient", default=10.0),
    )
```

From these declarations `jaxsnake.config` derives its schema (the tables, their keys and
kinds, the defaults of each model and the comments `--print-config` writes), `grid_sweep`
the units it records, and `jaxsnake.plot` its axis labels. `config_models` lists the
classes of one family that declare a `config_name` in their own body.
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = [
    "NUMBER",
    "INTEGER",
    "NUMBERS",
    "PEGS",
    "WALLS",
    "POINTS",
    "REQUIRED",
    "Parameter",
    "config_models",
    "supports_batch_minor",
]

NUMBER, INTEGER, NUMBERS = "number", "integer", "list of numbers"
# Arrays of rows: the obstacles of an environment and the waypoints of a path.
PEGS = "list of [x, y, radius] rows"
WALLS = "list of [x, y, angle] rows"
POINTS = "list of [x, y] points"


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One constructor parameter of a model, as a configuration and a plot see it.

    **Fields:**

    - `name`: the constructor's argument (and the field's name).
    - `unit`: its unit, `"1"` for a dimensionless number, `""` for a count.
    - `description`: a few words on what it is.
    - `default`: the value a configuration takes when it names this model and leaves the
      key out; `REQUIRED` when it must be given; None when it is optional and stays unset
      (the constructor's own default applies).
    - `kind`: `NUMBER`, `INTEGER`, `NUMBERS` (one per joint), or rows of numbers: `PEGS`,
      `WALLS`, `POINTS`.
    - `config_key`: the key in a configuration table, when it differs from `name`.
    """

    name: str
    unit: str
    description: str
    default: Any = None
    kind: str = NUMBER
    config_key: str | None = None

    @property
    def key(self) -> str:
        """The key of this parameter in a configuration table."""
        return self.config_key or self.name

    @property
    def comment(self) -> str:
        """The unit and the description, as `--print-config` writes them beside the key."""
        unit = "" if self.unit in ("", "1") else self.unit
        return ", ".join(part for part in (unit, self.description) if part)


def config_models(family: type) -> dict[str, type]:
    """`{config_name: class}` of every subclass of `family` that declares `config_name` in
    its own class body, in order of definition within each module."""
    import sys

    found: list[type] = []

    def visit(cls):
        for sub in cls.__subclasses__():
            if isinstance(sub.__dict__.get("config_name"), str) and sub not in found:
                found.append(sub)
            visit(sub)

    visit(family)
    modules = list(dict.fromkeys(cls.__module__ for cls in found))

    def definition_order(cls):
        namespace = list(vars(sys.modules[cls.__module__])) if cls.__module__ in sys.modules else []
        position = namespace.index(cls.__name__) if cls.__name__ in namespace else len(namespace)
        return modules.index(cls.__module__), position

    models: dict[str, type] = {}
    for cls in sorted(found, key=definition_order):
        models.setdefault(cls.config_name, cls)
    return models


def supports_batch_minor(model) -> bool:
    """Whether `model`'s own class declares `supports_batch_minor = True` in its body.

    The declaration says the class's code is written for trailing batch axes on its array
    leaves, so that a batch of it may be evaluated in the batch-minor layout of
    `jaxsnake._engine`; it is not inherited, since a subclass may override the methods it
    vouches for.
    """
    return bool(type(model).__dict__.get("supports_batch_minor", False))
