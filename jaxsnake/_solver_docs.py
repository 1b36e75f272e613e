r"""The documentation's tables of jaxsnake's solver rules, generated from
`jaxsnake._solver_rules`: the rules themselves (`rules_table`) and the default solver of
every friction law × controller × ground (`support_matrix`, over `representative_cases`).
`docs/hooks.py` writes them into the solver page when the site is built.
"""

from __future__ import annotations

from ._solver_rules import (
    DEFAULT_RULES,
    DEFAULT_STEPS,
    REQUIREMENTS,
    SolverRefusal,
    default_solver,
)
from ._solvers.moreau_time_stepping import DEFAULT_STEP
from .control import AbstractTorqueController, LinearisingPD, TorquePD, joint_state
from .robot import SnakeRobot

__all__ = ["representative_cases", "rules_table", "support_matrix"]


def rules_table() -> str:
    """`DEFAULT_RULES`, `DEFAULT_STEPS` and `REQUIREMENTS` as Markdown, for the
    documentation."""
    lines = ["| | case | default solver | why |", "| --- | --- | --- | --- |"]
    for k, rule in enumerate(DEFAULT_RULES, 1):
        lines.append(f"| {k} | {rule.case} | `{_solver_name(rule.solver())}` | {rule.why} |")
    lines += [
        "",
        "`MoreauTimeStepping`, given no `dt0`, steps at the first of these that holds, and "
        f"at {1e3 * DEFAULT_STEP:g} ms otherwise:",
        "",
        "| case | default step | why |",
        "| --- | --- | --- |",
    ]
    lines += [f"| {row.case} | {1e3 * row.step:g} ms | {row.why} |" for row in DEFAULT_STEPS]
    lines += ["", "A solver is refused, with a message that says what to change, where:", ""]
    lines += [f"- {requirement.summary}." for requirement in REQUIREMENTS]
    return "\n".join(lines)


def _solver_name(solver) -> str:
    name = type(solver).__name__
    return f"diffrax.{name}" if type(solver).__module__.startswith("diffrax") else name


class _OwnTorqueController(AbstractTorqueController):
    """A torque controller of one's own, written through the documented hook only (a PD
    law on the joint error): the support matrix's fourth column."""

    def torque(self, robot, x, reference):
        phi, phi_dot = joint_state(robot, x)
        phi_ref, phi_ref_dot, _ = reference
        return 20.0 * (phi_ref - phi) + 2.0 * (phi_ref_dot - phi_dot)


def representative_cases() -> dict:
    """One robot and controller for every friction law × controller × ground of the
    support matrix: `{(friction, controller, ground): (robot, controller)}`."""
    from .environment import Environment
    from .friction import CoulombFriction, DirectionalCoulombFriction, ViscousFriction

    frictions = {
        "viscous": ViscousFriction(1.0, 10.0),
        "smoothed Coulomb": CoulombFriction(0.1, 1.0, smoothing=1e-3),
        "exact Coulomb": CoulombFriction(0.1, 1.0),
        "exact directional": DirectionalCoulombFriction(0.1, 0.5, 1.0),
    }
    controllers = {
        "LinearisingPD": LinearisingPD(20.0, 5.0),
        "TorquePD": TorquePD(5.0, 0.5),
        "TorquePD, max_torque": TorquePD(50.0, 5.0, max_torque=3.0),
        "own torque controller": _OwnTorqueController(),
    }
    grounds = {
        "open": Environment(),
        "slope": Environment(slope=0.1),
        "pegs": Environment(pegs=[[0.0, 0.2, 0.03]]),
    }
    cases = {}
    for friction_name, friction in frictions.items():
        for ground_name, ground in grounds.items():
            robot = SnakeRobot(6, 0.07, 1.0, friction, environment=ground)
            for controller_name, controller in controllers.items():
                cases[friction_name, controller_name, ground_name] = (robot, controller)
    return cases


def support_matrix() -> str:
    """The default solver of every case of `representative_cases`, as a Markdown table
    (rows: friction law and ground; columns: controller), with "refused" and its reason
    where no solver applies."""
    cases = representative_cases()
    controllers = list(dict.fromkeys(key[1] for key in cases))
    rows = list(dict.fromkeys((key[0], key[2]) for key in cases))
    header = [f"`{c}`" if c.isidentifier() else c for c in controllers]
    lines = [
        "| friction | ground | " + " | ".join(header) + " |",
        "| --- | --- | " + " | ".join("---" for _ in controllers) + " |",
    ]
    refusals: dict[str, int] = {}
    for friction_name, ground_name in rows:
        cells = []
        for controller_name in controllers:
            robot, controller = cases[friction_name, controller_name, ground_name]
            try:
                cells.append(f"`{_solver_name(default_solver(robot, controller))}`")
            except SolverRefusal as refusal:
                mark = refusals.setdefault(refusal.summary, len(refusals) + 1)
                cells.append(f"refused ({mark})")
        lines.append(f"| {friction_name} | {ground_name} | " + " | ".join(cells) + " |")
    if refusals:
        lines.append("")
        lines += [f"({mark}) {summary}" for summary, mark in refusals.items()]
    return "\n".join(lines)
