r"""The snake on a ground plane in MuJoCo, with anisotropic Coulomb contact friction: the peer
of the workload WC (W with the Coulomb law (2.17)–(2.19), $\mu_t = 0.1$, $\mu_n = 1$).

**The model.** The chain of `mujoco_chain` (N links of half length $l$, mass $m$,
$J = ml^2/3$ about z; slide x, slide y and a hinge about z at the tail link, then N − 1
hinges about z), now with gravity on and a slide along z at the base. The chain is rigid
in z, so it stays planar and horizontal, and the one vertical degree of freedom lets the
plane carry its weight (without one the contacts' normal rows act on no degree of freedom
and carry no load, so there is no friction either). Each link has a capsule for looks (no
contacts) and a contact capsule of radius $r$ whose segment, $2\cdot$`contact_half_length`
long, is centred on the link's CM along its axis, paired with the plane by
`<pair condim="3" friction="mu_t mu_n 0 0 0">`; no other geoms collide.

**The friction is along and across the link.** MuJoCo orients a contact's tangent plane
by its collider and does not document how ("it can be seen in the visualizer", modeling
chapter, contact parameters). The capsule–plane collider (`mjc_PlaneCapsule`,
`engine_collision_primitive.c`) runs a sphere–plane test at each end of the capsule's
segment and sets the first tangent of both contact frames to the capsule's axis, and a
maintainer names capsule–plane as the collider to use for anisotropic friction for that
reason (google-deepmind/mujoco issue #67; for other colliders the tangents follow the
world's axes or are arbitrary). The first pair coefficient acts along the first tangent,
so `friction="mu_t mu_n"` is $\mu_t$ along the link and $\mu_n$ across it. The tests
check it: every contact frame's first tangent is its link's axis, and a straight chain
sliding along its links slows at $\mu_t g$, across them at $\mu_n g$, on a straight path.

**Options.** MuJoCo's defaults for the solver (Newton, tolerance 1e-8), the contact
softness (solref 0.02 s with damping ratio 1, solimp 0.9 0.95 0.001) and impratio (1),
the `implicitfast` integrator, and the *elliptic* cone instead of the default pyramidal
one (below). The time step is the benchmark's to choose
(`benchmarks/sections/mujoco_contact_baseline.py`, which also times the pyramidal cone
and the CG solver and records the loads and heights quoted in words here).

**What these contacts model differently from the book's law:**

- *The cone.* (2.17) is a box: under oblique slip a link feels $\mu_t mg$ along and
  $\mu_n mg$ across itself at once. The elliptic cone bounds the friction by
  $(f_t/\mu_t)^2 + (f_n/\mu_n)^2 \le f_N^2$, the ellipse inscribed in the box, and a
  sliding contact's force lies on it in the direction of maximal dissipation,
  $\mathbf f \propto -(\mu_t^2 v_t, \mu_n^2 v_n)$. The two agree for slip along or across
  a link. At a slip angle of 10° the book gives $(0.1, 1)\,f_N$ and the ellipse
  $(0.05, 0.87)\,f_N$: the tangential force falls once $|v_n| \gtrsim (\mu_t/\mu_n)|v_t|$,
  and the normal force below that. The pyramidal cone is the rhombus inscribed in the
  ellipse; under slip its force sits at a corner, all along or all across the link,
  further still from (2.17), and it shares the weight among the contacts more unevenly.
- *Regularisation and creep at stick.* The friction rows of an elliptic cone have no
  position error: their reference acceleration is $-b\,v$ with
  $b = 2/(0.95 \times 0.02\ \mathrm{s}) \approx 105\ \mathrm{s}^{-1}$. Inside the cone
  the force is about $m_{eff}\,b\,v$, viscous, and it reaches the Coulomb bound only
  above a slip speed of order $\mu f_N / (m_{eff}\,b)$: centimetres per second across a
  link (ten times less along it), the order of the snake's own normal slip. Below it a
  link's slip decays exponentially instead of stopping; jaxsnake's smoothed law has a
  velocity scale of 1e-3 m/s and its exact law none. (A shorter friction time constant,
  `solreffriction`, sharpens this, but barely moves the snake.)
- *Soft normal contact.* The capsules sink into the plane under their weight, by
  hundredths of a millimetre, and a sliding contact pushes back harder than a resting
  one (MuJoCo's convex model starts slip through motion along the normal), so the chain
  chatters on the plane: its height moves by tens of µm, more under fast gaits, and the
  total normal force swings from step to step between zero and more than the weight,
  equal to N m g only on average. A sudden sideways kick makes the chain hop.
- *Normal load distribution.* The book puts $mg$ on every link. Here the chain is rigid
  in z with one vertical degree of freedom, so the share of its weight on each of the
  2N contacts is set by the solver's regularisation, not by statics, and it swings from
  zero to a few times $mg$ during the gait. (A slide along z on every link shares it more
  evenly, at two to three times the cost per step, with little change to the motion.)
- *Contact points.* (2.17) acts at each link's CM. The capsule–plane collider puts a
  contact at each end of the capsule's segment, so the contact capsule is short: its
  contacts sit `contact_half_length` either side of the CM. A capsule as long as the
  link puts them at the joints, adds a friction torque about every CM, and slows the
  snake markedly (the section measures it).
- *Integration.* A fixed step, with the contact forces found once per step from the
  state at its start, against jaxsnake's adaptive steps to a tolerance.

**Control.** The joints have the PD servos of `mujoco_chain` (`<position kp>` and
`<velocity kv>`) with ten times its gains ($k_p$ = 200 N m/rad, $k_v$ = 2 N m s/rad),
since Coulomb friction needs about ten times the torques of W (several N m). They are
commanded with the joint motion that jaxsnake's `LinearisingPD(20, 5)` (2.44) gives the
joints from rest: the lateral-undulation reference less its decaying tracking error
(`_mujoco_snake.controls` with `error_gains`). The plain reference steps away from the
straight joints at t = 0, and the servos' jerk throws the chain off the plane by up to a
millimetre.

The figures are comparable in throughput (same N, horizon and kind of gait) and
qualitatively in motion (direction and rough speed), not to solver tolerance.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from benchmarks.baselines._mujoco_snake import (
    chain_xml,
    cm_positions,
    controls,
    initial_states,
    rollout,
    servo_xml,
)

__all__ = [
    "ContactSpec",
    "build_model",
    "controls",
    "initial_states",
    "run",
    "cm_positions",
    "height_address",
    "link_contact_forces",
    "load_statistics",
]

CONES = ("elliptic", "pyramidal")
SOLVERS = ("Newton", "CG", "PGS")


@dataclasses.dataclass(frozen=True)
class ContactSpec:
    """The MuJoCo chain on a plane: geometry, friction, contact and servo parameters, step."""

    n_links: int = 10
    half_length: float = 0.07
    mass: float = 1.0
    mu_t: float = 0.1
    mu_n: float = 1.0
    g: float = 9.81
    kp: float = 200.0  # N m / rad
    kv: float = 2.0  # N m s / rad
    # A torque limit (N m): each joint then has one PD servo whose total force is clipped,
    # as `TorquePD(kp, kv, max_torque)`; None: a position and a velocity servo, unlimited.
    max_torque: float | None = None
    # The gains of the linearising PD (2.44) whose joint motion the servos are given;
    # None: the plain lateral-undulation reference.
    error_gains: tuple[float, float] | None = (20.0, 5.0)
    timestep: float = 0.002
    integrator: str = "implicitfast"
    cone: str = "elliptic"
    impratio: float = 1.0
    solver: str = "Newton"
    tolerance: float = 1e-8
    capsule_radius: float = 0.01
    contact_half_length: float = 0.001

    def __post_init__(self):
        if not (isinstance(self.n_links, int) and self.n_links >= 2):
            raise ValueError(f"n_links must be an integer >= 2, got {self.n_links!r}")
        for name in (
            "half_length", "mass", "g", "kp", "timestep", "impratio", "tolerance", "capsule_radius",
        ):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("mu_t", "mu_n", "kv"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)!r}")
        if self.max_torque is not None and not self.max_torque > 0:
            raise ValueError(f"max_torque must be positive or None, got {self.max_torque!r}")
        if not 0 < self.contact_half_length <= self.half_length:
            raise ValueError(
                f"contact_half_length must be in (0, half_length], got {self.contact_half_length!r}"
            )
        if self.cone not in CONES:
            raise ValueError(f"cone must be one of {CONES}, got {self.cone!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")

    @property
    def inertia(self) -> float:
        return self.mass * self.half_length**2 / 3


def build_model(spec: ContactSpec) -> mujoco.MjModel:
    """The MJCF chain on a plane compiled to an `MjModel`; link 1 (the tail) carries the base.

    The base joints are `x`, `y`, `z` (slides) and `rz` (a hinge about z); the contact
    capsule of link i is the geom `contact{i}`. At `qpos0` the chain is straight with its
    CM at the origin and its capsules touching the plane.
    """
    n, l, m, r, s = (
        spec.n_links,
        spec.half_length,
        spec.mass,
        spec.capsule_radius,
        spec.contact_half_length,
    )
    # Rotations about the link's own axes are not degrees of freedom: J about every axis.
    J = spec.inertia
    inertial = f'<inertial pos="0 0 0" mass="{m}" diaginertia="{J} {J} {J}"/>'

    def geoms(i):
        return (
            f'<geom type="capsule" fromto="{-l} 0 0 {l} 0 0" size="{r}" mass="0" '
            'contype="0" conaffinity="0" group="1"/>'
            f'<geom name="contact{i}" type="capsule" fromto="{-s} 0 0 {s} 0 0" size="{r}" '
            'mass="0" contype="0" conaffinity="0"/>'
        )

    base_joints = (
        '<joint name="x" type="slide" axis="1 0 0"/>'
        '<joint name="y" type="slide" axis="0 1 0"/>'
        '<joint name="z" type="slide" axis="0 0 1"/>'
        '<joint name="rz" type="hinge" axis="0 0 1"/>'
    )
    # The first friction coefficient acts along the contact frame's first tangent, which
    # the capsule-plane collider sets to the capsule's axis: mu_t along the link.
    pairs = "".join(
        f'<pair geom1="floor" geom2="contact{i}" condim="3" '
        f'friction="{spec.mu_t} {spec.mu_n} 0 0 0"/>'
        for i in range(1, n + 1)
    )
    xml = f"""<mujoco model="snake on a plane">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{spec.timestep}" gravity="0 0 {-spec.g}" integrator="{spec.integrator}"
          cone="{spec.cone}" impratio="{spec.impratio}" solver="{spec.solver}"
          tolerance="{spec.tolerance}"/>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" contype="0" conaffinity="0"/>
    {chain_xml(n, l, inertial, geoms, base_joints, height=r)}
  </worldbody>
  <contact>{pairs}</contact>
  <actuator>{_actuators(spec)}</actuator>
</mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def _actuators(spec: ContactSpec) -> str:
    r"""The joints' servos. With `max_torque`, one `<general>` actuator per joint with the
    affine bias $-k_p q - k_v\dot q$ and gain $k_p$, its force clipped to the limit: on
    the control $q_{cmd} + (k_v/k_p)\dot q_{cmd}$ it is the clipped PD torque
    $\mathrm{clip}(k_p(q_{cmd} - q) + k_v(\dot q_{cmd} - \dot q), \pm\tau)$."""
    if spec.max_torque is None:
        return servo_xml(spec.n_links, spec.kp, spec.kv)
    return "".join(
        f'<general joint="j{i}" gainprm="{spec.kp}" biastype="affine" '
        f'biasprm="0 {-spec.kp} {-spec.kv}" forcelimited="true" '
        f'forcerange="{-spec.max_torque} {spec.max_torque}"/>'
        for i in range(1, spec.n_links)
    )


def _commands(spec: ContactSpec, ctrl: np.ndarray) -> np.ndarray:
    """`controls`' per-joint pairs [q_cmd, q̇_cmd] as the controls of `_actuators`."""
    if spec.max_torque is None:
        return ctrl
    return ctrl[..., 0::2] + (spec.kv / spec.kp) * ctrl[..., 1::2]


def height_address(model: mujoco.MjModel) -> int:
    """The qpos address of the base's slide along z: the chain's height above where its
    capsules touch the plane (negative: they penetrate it)."""
    return int(model.joint("z").qposadr[0])


def link_contact_forces(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Per link, the sum of its contacts' forces in their contact frames, shape `(N, 3)`:
    [normal, along the first tangent (the capsule's axis), along the second], the force of
    the plane on the link (`mj_contactForce`)."""
    out = np.zeros((model.nbody - 1, 3))
    force = np.zeros(6)
    for k in range(data.ncon):
        mujoco.mj_contactForce(model, data, k, force)
        contact = data.contact[k]
        body = model.geom_bodyid[
            contact.geom2 if model.geom_bodyid[contact.geom1] == 0 else contact.geom1
        ]
        out[body - 1] += force[:3]
    return out


def load_statistics(spec: ContactSpec, gait, t1: float, *, t_from: float | None = None) -> dict:
    """The contacts' normal loads and the chain's height over one rollout of the gait
    `(amplitude, angular_frequency, phase_shift)`, stepped with `mj_step`, from `t_from`
    (default: 1 s or t1/2, whichever is earlier, after the start-up) to `t1`.

    **Returns:** the total normal force over the chain's weight N m g (mean, min, max, and
    the fraction of steps on which it is below half the weight), each link's normal force
    over its weight m g (1st and 99th percentiles over links and steps, max), and the
    height's range (m; see `height_address`).
    """
    t_from = min(1.0, t1 / 2) if t_from is None else t_from
    model = build_model(spec)
    data = mujoco.MjData(model)
    nstep = int(round(t1 / spec.timestep))
    [ctrl] = _commands(spec, controls(spec, *([v] for v in gait), nstep, error_gains=spec.error_gains))
    z = height_address(model)
    loads, heights = [], []
    for k in range(nstep):
        data.ctrl[:] = ctrl[k]
        mujoco.mj_step(model, data)
        if data.time > t_from:
            loads.append(link_contact_forces(model, data)[:, 0] / (spec.mass * spec.g))
            heights.append(data.qpos[z])
    loads = np.asarray(loads)
    total = loads.mean(axis=1)
    return {
        "gait": [float(v) for v in gait],
        "from_s": t_from,
        "total_over_weight_mean": float(total.mean()),
        "total_over_weight_min": float(total.min()),
        "total_over_weight_max": float(total.max()),
        "fraction_of_steps_total_below_half_weight": float(np.mean(total < 0.5)),
        "link_over_weight_p1": float(np.percentile(loads, 1)),
        "link_over_weight_p99": float(np.percentile(loads, 99)),
        "link_over_weight_max": float(loads.max()),
        "height_min_m": float(np.min(heights)),
        "height_max_m": float(np.max(heights)),
    }


def run(
    spec: ContactSpec,
    amplitude,
    angular_frequency,
    phase_shift,
    t1: float,
    *,
    times=(),
    nthread: int = 2,
    chunk: int = 128,
    model: mujoco.MjModel | None = None,
) -> dict:
    """Roll out B chains on the plane for `t1` seconds with `mujoco.rollout`, `chunk`
    rollouts per call on `nthread` threads (each with its own `MjData`), from rest,
    straight, at `qpos0`.

    **Arguments:** the chain `spec`; the per-rollout gait parameters (sequences of length
    B); the horizon `t1` (s); `times`, extra times at which to report the CM position.

    **Returns:** what `_mujoco_snake.rollout` returns (`qpos`, `qvel`, `position`,
    `positions`, `max_speed`, `finite`, timings, `nstep`), and per rollout the lowest and
    highest height of the chain over the rollout, `height_min` and `height_max` (m, from
    where the capsules touch the plane: negative is penetration, positive lift-off).
    """
    model = build_model(spec) if model is None else model
    nstep = int(round(t1 / spec.timestep))
    gait = [np.asarray(v, dtype=np.float64) for v in (amplitude, angular_frequency, phase_shift)]
    z = height_address(model)

    def summaries(qpos, qvel):
        return {"height_min": qpos[..., z].min(axis=1), "height_max": qpos[..., z].max(axis=1)}

    return rollout(
        model,
        lambda sl: _commands(
            spec, controls(spec, *(v[sl] for v in gait), nstep, error_gains=spec.error_gains)
        ),
        gait[0].shape[0],
        nstep,
        spec.timestep,
        times=times,
        nthread=nthread,
        chunk=chunk,
        summaries=summaries,
    )
