"""Parameters by name: the array leaves of `(robot, gait, controller)`, each with its
dotted path and its batch axis.

One way of naming a parameter serves the whole package. A leaf is named by its path in
the pytree, attribute by attribute from the root: `"robot.friction.cn"`,
`"gait.amplitude"`, `"gait.gait.amplitude"` for the gait inside a `HeadingControl`, and
`"[0]"` or `"['key']"` for the items of a sequence or a dict. `sweep` uses the paths to
report batch-size mismatches, `grid_sweep` to find the parameter a grid names (the last
part alone when it is unambiguous), and `optimise_gait` to key its bounds (paths within
the gait, without the root).

A leaf's natural number of dimensions is read from its field's metadata
(`eqx.field(metadata={"ndim": 1})` for a per-joint vector, 0 otherwise); one more
leading axis than that is a batch axis.
"""

from __future__ import annotations

import dataclasses
import re

import equinox as eqx
import jax
import numpy as np

__all__ = [
    "ROOTS",
    "ParameterLeaf",
    "array_leaf_paths",
    "batch_size",
    "batched_parameters",
    "declared_parameter",
    "parameter_leaves",
    "path_name",
    "resolve_parameter_name",
    "take_rollouts",
]

ROOTS = ("robot", "gait", "controller")


def _key_name(key) -> str:
    if isinstance(key, jax.tree_util.GetAttrKey):
        return f".{key.name}"
    if isinstance(key, jax.tree_util.SequenceKey):
        return f"[{key.idx}]"
    if isinstance(key, jax.tree_util.DictKey):
        return f"[{key.key!r}]"
    return f"[{key}]"


def path_name(keys, root: str | None = None) -> str:
    """The dotted name of the pytree path `keys` (from `jax.tree_util.tree_flatten_with_path`),
    starting with `root` when given: `path_name(keys, "robot")` is `"robot.friction.cn"`,
    `path_name(keys)` is `"friction.cn"`."""
    name = "".join(_key_name(k) for k in keys)
    return name.lstrip(".") if root is None else root + name


def array_leaf_paths(tree) -> tuple[str, ...]:
    """The names (`path_name`, without a root) of every array leaf of `tree`, in order."""
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return tuple(path_name(keys) for keys, leaf in flat if eqx.is_array(leaf))


def _natural_ndim(root, keys) -> int:
    """The `ndim` metadata of the innermost equinox Module field on the path, else 0."""
    ndim, node = 0, root
    for key in keys:
        if isinstance(node, eqx.Module) and isinstance(key, jax.tree_util.GetAttrKey):
            fields = {f.name: f for f in dataclasses.fields(node)}
            field = fields.get(key.name)
            ndim = 0 if field is None else int(field.metadata.get("ndim", 0))
            node = getattr(node, key.name)
        elif isinstance(key, jax.tree_util.SequenceKey):
            node = node[key.idx]
        elif isinstance(key, jax.tree_util.DictKey):
            node = node[key.key]
        else:
            break
    return ndim


@dataclasses.dataclass(frozen=True)
class ParameterLeaf:
    path: str  # e.g. "robot.friction.cn"
    value: object  # a NumPy array for an array leaf, else the leaf itself
    natural_ndim: int

    @property
    def is_array(self) -> bool:
        return isinstance(self.value, np.ndarray)

    @property
    def name(self) -> str:
        return re.split(r"[.\[]", self.path)[-1].rstrip("]")


def parameter_leaves(trees: tuple) -> tuple[list[ParameterLeaf], jax.tree_util.PyTreeDef]:
    """Every leaf of `(robot, gait, controller)` with its dotted path and natural ndim.

    Static fields are part of the tree structure and None fields have no leaves, so
    neither appears.
    """
    flat, treedef = jax.tree_util.tree_flatten_with_path(trees)
    leaves = []
    for keys, value in flat:
        path = path_name(keys[1:], ROOTS[keys[0].idx])
        ndim = _natural_ndim(trees[keys[0].idx], keys[1:])
        if eqx.is_array(value):
            value = np.asarray(value)
        leaves.append(ParameterLeaf(path, value, ndim))
    return leaves, treedef


def batch_size(
    leaves: list[ParameterLeaf], x0: np.ndarray, state_size: int
) -> tuple[int, set[str]]:
    """The common batch size B and the paths of the batched leaves; ValueError on mismatch."""
    candidates = [(leaf.path, leaf.value, leaf.natural_ndim) for leaf in leaves if leaf.is_array]
    size, batched = _common_batch(candidates, x0, state_size)
    return (1 if size is None else size), batched


def batched_parameters(trees: tuple, x0, state_size: int) -> tuple[int | None, set[str]]:
    """`batch_size` of `(robot, gait, controller)` and `x0` (an array of shape `(2N+4,)` or
    `(B, 2N+4)`, or anything with `shape` and `ndim`), read from the leaves' shapes alone,
    so that it works on traced arrays too. B is None when nothing is batched."""
    flat, _ = jax.tree_util.tree_flatten_with_path(trees)
    candidates = [
        (
            path_name(keys[1:], ROOTS[keys[0].idx]),
            value,
            _natural_ndim(trees[keys[0].idx], keys[1:]),
        )
        for keys, value in flat
        if eqx.is_array(value)
    ]
    return _common_batch(candidates, x0, state_size)


def _common_batch(candidates, x0, state_size: int) -> tuple[int | None, set[str]]:
    first: tuple[str, int] | None = None
    batched = set()
    candidates = list(candidates) + [("x0", x0, 1)]
    for path, value, natural in candidates:
        if value.ndim <= natural:
            continue
        if value.ndim > natural + 1:
            raise ValueError(
                f"{path} has shape {value.shape}: at most one leading batch axis is allowed "
                f"on a leaf of {natural} dimension(s)"
            )
        size = value.shape[0]
        if size == 0:
            raise ValueError(f"{path} has batch size 0: a batch needs at least one rollout")
        if first is None:
            first = (path, size)
        elif size != first[1]:
            raise ValueError(
                f"{path} has batch size {size} but {first[0]} has {first[1]}; every batched "
                "leaf must have the same leading batch size"
            )
        batched.add(path)
    if x0.shape[-1] != state_size:
        raise ValueError(
            f"x0 must have shape ({state_size},) or (B, {state_size}) (the state "
            f"[theta, p, theta_dot, p_dot]), got shape {x0.shape}"
        )
    return (None if first is None else first[1]), batched


def take_rollouts(leaves, batched, index: np.ndarray) -> list:
    """The leaves of the rollouts `index`, each with a leading axis of len(index)."""
    out = []
    for leaf in leaves:
        if not leaf.is_array:
            out.append(leaf.value)
        elif leaf.path in batched:
            out.append(leaf.value[index])
        else:
            out.append(np.broadcast_to(leaf.value, (len(index),) + leaf.value.shape))
    return out


def resolve_parameter_name(names_to_paths: dict[str, int], name: str, valid: list[str]) -> str:
    """The path in `names_to_paths` that `name` denotes: a dotted path, or the last part of
    exactly one path. ValueError naming the parameter otherwise; `valid` lists the names
    offered in the message."""
    if not isinstance(name, str):
        raise TypeError(f"grid keys must be parameter names (str), got {name!r}")
    if "." in name:
        if name in names_to_paths:
            return name
        raise ValueError(f"grid: unknown parameter {name!r}; valid names are {', '.join(valid)}")
    matches = [path for path in names_to_paths if path.rsplit(".", 1)[-1] == name]
    if len(matches) == 1:
        return matches[0]
    if not matches:
        raise ValueError(f"grid: unknown parameter {name!r}; valid names are {', '.join(valid)}")
    raise ValueError(
        f"grid: parameter {name!r} is ambiguous ({', '.join(matches)}); use a dotted path. "
        f"Valid names are {', '.join(valid)}"
    )


def declared_parameter(tree, names: list[str]):
    """The `jaxsnake._schema.Parameter` that the model owning the field at the attribute
    path `names` of `tree` declares for it (its unit and meaning), or None."""
    owner = tree
    for name in names[:-1]:
        owner = getattr(owner, name, None)
    for parameter in getattr(type(owner), "config_parameters", ()):
        if parameter.name == names[-1]:
            return parameter
    return None
