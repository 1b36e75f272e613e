r"""The same planar snake as a MuJoCo model, rolled out in parallel with `mujoco.rollout`.

What a user would pick instead of `jaxsnake`: a chain of N capsule links on a planar free
base (slide x, slide y and a hinge about z at the tail link, link 1), then N − 1 hinges about
z, with the masses and the moment of inertia $J = ml^2/3$ of the book's links and gravity
off (the motion is planar by construction, there is no ground contact).

**Friction.** MuJoCo has no anisotropic viscous ground friction; its closest built-in
forces are the fluid models. This model uses the inertia-box model (`density`,
`viscosity` in `<option>`), which acts per axis of each body's equivalent inertia box:

- a linear, isotropic Stokes term $-6\pi\beta r_{eq}\mathbf v$; $\beta$ is set so that
  this is exactly $c_t\mathbf v$;
- a quadratic term $-2\rho r_j r_k |v_i| v_i$ on each box axis $i$. The link's inertia
  about its own axis is set so the box is $2l$ long and $2\delta$ wide and deep with
  $\delta = l/1000$, so the tangential quadratic term is $l/\delta = 1000$ times weaker
  than the normal one, and $\rho$ is set so that the normal force equals $c_n v_n$ at the
  normal link speed $v^*$ (by default the RMS link-frame normal speed of a `jaxsnake`
  rollout of the benchmark's gait).

So the normal friction is $c_t v_n + (c_n - c_t) v_n |v_n| / v^*$ instead of $c_n v_n$:
equal at $|v_n| = v^*$, weaker below and stronger above; the tangential friction is
$c_t v_t + (c_n - c_t)(\delta/l) v_t |v_t| / v^*$, within 1 % of $c_t v_t$ for
$|v_t| \le v^*$ and 4 % at the RMS tangential speed, about $4 v^*$. The model adds an angular drag
torque about each link's CM that (2.33) does not have. The figures are comparable in
throughput (same N, horizon and kind of gait), and qualitatively in motion (direction
and rough speed), not to solver tolerance.

**Control.** Each joint has a position servo and a velocity servo (`<position kp>` and
`<velocity kv>`), driven open loop with the joint reference of lateral undulation and its
rate, $u = k_p(q_{ref} - q) + k_v(\dot q_{ref} - \dot q)$: a PD servo, not the
linearising controller (2.44). MuJoCo's hinge angle from link i to link i + 1 is
$\theta_{i+1} - \theta_i = -\phi_i$ (2.1), so the references enter with a minus sign.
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

__all__ = ["ChainSpec", "build_model", "controls", "initial_states", "run", "cm_positions"]


@dataclasses.dataclass(frozen=True)
class ChainSpec:
    """The MuJoCo chain: geometry, fluid parameters, servo gains and time step."""

    n_links: int = 10
    half_length: float = 0.07
    mass: float = 1.0
    ct: float = 1.0
    cn: float = 10.0
    normal_speed: float = 0.1  # v*, m/s, where the normal drag equals cn * v
    kp: float = 20.0  # N m / rad
    kv: float = 0.4  # N m s / rad
    timestep: float = 0.005
    integrator: str = "implicitfast"
    capsule_radius: float = 0.01

    @property
    def box_half_width(self) -> float:
        return self.half_length / 1000

    @property
    def inertia(self) -> float:
        return self.mass * self.half_length**2 / 3

    def fluid_parameters(self) -> tuple[float, float]:
        """(density, viscosity) of the medium, from ct, cn and v* as in the module docstring."""
        l, d = self.half_length, self.box_half_width
        r_eq = (l + 2 * d) / 3
        viscosity = self.ct / (6 * np.pi * r_eq)
        density = (self.cn - self.ct) / (2 * l * d * self.normal_speed)
        return density, viscosity


def build_model(spec: ChainSpec) -> mujoco.MjModel:
    """The MJCF chain compiled to an `MjModel`; link 1 (the tail) carries the planar base."""
    n, l, m, d = spec.n_links, spec.half_length, spec.mass, spec.box_half_width
    # Inertia about the link's own axis chosen so the equivalent inertia box is d wide and
    # deep; about z (and y) the book's J = m l^2 / 3. The box is then sqrt(l^2 - d^2)
    # long instead of l, a 5e-5 relative difference.
    inertial = (
        f'<inertial pos="0 0 0" mass="{m}" '
        f'diaginertia="{2 * m * d**2 / 3} {spec.inertia} {spec.inertia}"/>'
    )
    # The capsule is for looks only: no mass, no contacts.
    geom = (
        f'<geom type="capsule" fromto="{-l} 0 0 {l} 0 0" size="{spec.capsule_radius}" '
        'mass="0" contype="0" conaffinity="0"/>'
    )
    density, viscosity = spec.fluid_parameters()
    base_joints = (
        '<joint name="x" type="slide" axis="1 0 0"/>'
        '<joint name="y" type="slide" axis="0 1 0"/>'
        '<joint name="rz" type="hinge" axis="0 0 1"/>'
    )
    xml = f"""<mujoco model="snake">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{spec.timestep}" gravity="0 0 0" density="{density}"
          viscosity="{viscosity}" integrator="{spec.integrator}"/>
  <worldbody>{chain_xml(n, l, inertial, lambda i: geom, base_joints)}</worldbody>
  <actuator>{servo_xml(n, spec.kp, spec.kv)}</actuator>
</mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def run(
    spec: ChainSpec,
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
    """Roll out B chains for `t1` seconds with `mujoco.rollout`, `chunk` rollouts per call,
    the servos commanded with the lateral-undulation reference (`controls`).

    Each call gets `nthread` threads, each with its own `MjData`.

    **Arguments:** the chain `spec`; the per-rollout gait parameters (sequences of length
    B); the horizon `t1` (s); `times`, extra times at which to report the CM position.

    **Returns:** a dict with `qpos` and `qvel` at `t1` (shapes `(B, nq)`, `(B, nv)`), the
    CM `position` at `t1`, `positions` at `times` (shape `(B, len(times), 2)`),
    `max_speed` (the largest |qvel| entry over the rollout, shape `(B,)`), `finite`, the
    seconds spent building controls (`control_s`) and in `mujoco.rollout`
    (`rollout_s`, wall and `rollout_cpu_s`), and `nstep`.
    """
    model = build_model(spec) if model is None else model
    nstep = int(round(t1 / spec.timestep))
    gait = [np.asarray(v, dtype=np.float64) for v in (amplitude, angular_frequency, phase_shift)]
    return rollout(
        model,
        lambda sl: controls(spec, *(v[sl] for v in gait), nstep),
        gait[0].shape[0],
        nstep,
        spec.timestep,
        times=times,
        nthread=nthread,
        chunk=chunk,
    )
