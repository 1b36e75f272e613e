"""Write the example notebooks from the cell sources below, and execute them.

Usage, from the repository root:

    python notebooks/_build.py                # write and execute all four at full size
    python notebooks/_build.py 02_gait_maps   # only the notebooks named
    python notebooks/_build.py --no-execute   # write them without outputs
    python notebooks/_build.py --quick        # execute in quick mode (smaller problems)

Each notebook is executed by `nbclient` with the `python3` kernel, from this folder, and
saved with its outputs (written atomically). The code cells are formatted by `ruff format`
before execution when ruff is installed, so the saved notebooks pass `ruff format --check`.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time

import nbformat

HERE = pathlib.Path(__file__).resolve().parent

FIRST_CELL = """\
import jax

jax.config.update("jax_enable_x64", True)
"""


def md(text: str) -> nbformat.NotebookNode:
    return nbformat.v4.new_markdown_cell(textwrap.dedent(text).strip())


def code(text: str) -> nbformat.NotebookNode:
    return nbformat.v4.new_code_cell(textwrap.dedent(text).strip())


# ---------------------------------------------------------------------------------------
# 01 Model tour
# ---------------------------------------------------------------------------------------

MODEL_TOUR = [
    md(r"""
    # A tour of the model

    This notebook evaluates, one by one, every quantity of the *complex model* of a planar
    N-link snake robot in chapter 2 of Liljebäck, Pettersen, Stavdahl and Gravdahl,
    *Snake Robots* (Springer 2013), on one robot in one state:

    | quantity | jaxsnake | book |
    | --- | --- | --- |
    | joint angles $\phi = \mathbf D\theta$ | `to_joint_coordinates` | (2.1) |
    | heading $\bar\theta$ | `heading` | (2.2) |
    | forward velocity $\bar v_t$ | `forward_velocity` | (2.5) |
    | link CM positions | `link_positions` | (2.11) |
    | link CM velocities | `link_velocities`, `kinematics.link_velocities_sigma` | (2.12), (2.13)–(2.14) |
    | ground friction forces | `friction_forces` with each friction law | (2.16)–(2.25) |
    | $\mathbf M_\theta$, $\mathbf W$ | `dynamics.mass_matrix`, `dynamics.coriolis_matrix` | (2.34a)–(2.34b) |
    | the model $\dot{\mathbf x} = \mathbf F(\mathbf x, \mathbf u)$ | `dynamics` | (2.33)–(2.35) |
    | joint constraint forces | `constraint_forces` | (2.32) |
    | joint coordinates and the model in them | `to_joint_coordinates`, `joint_space_model` | (2.36)–(2.41) |
    | partial feedback linearisation | `linearising_torque` | (2.44)–(2.45) |
    | the control-affine form | `control_affine` | (2.46)–(2.48) |

    It then draws the robot with its friction forces, shows with two short rollouts that
    isotropic viscous friction cannot move the centre of mass (CM) while anisotropic
    friction propels it (Sect. 2.5), and checks along a rollout that the linearising
    controller (2.44) makes the joint accelerations equal the new input,
    $\ddot\phi = \bar{\mathbf u}$ (2.45a).
    """),
    code(FIRST_CELL),
    code(r"""
    import os

    # Quick mode (JAXSNAKE_NOTEBOOK_QUICK=1) shortens the rollouts.
    QUICK = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK") == "1"
    T_ROLLOUT = 6.0 if QUICK else 20.0  # rollout horizon (s)
    N_SAVE = 121 if QUICK else 401  # save times per rollout
    """),
    code(r"""
    %matplotlib inline
    import jax.numpy as jnp
    import matplotlib
    import numpy as np

    import jaxsnake as js
    import jaxsnake.plot as jsplot
    from jaxsnake.dynamics import coriolis_matrix, mass_matrix
    from jaxsnake.kinematics import difference_matrix, link_velocities_sigma, split_state

    matplotlib.rcParams["figure.dpi"] = 80
    np.set_printoptions(precision=4, suppress=True, linewidth=100)
    """),
    md(r"""
    ## The robot and a state

    A robot like the book's: N = 10 links of half-length $l$ = 0.07 m and mass
    $m$ = 1 kg, with $J = ml^2/3$ (Sect. 2.3) and anisotropic viscous friction
    $c_t$ = 1, $c_n$ = 10 N s/m (2.22). The state is
    $\mathbf x = [\theta, \mathbf p, \dot\theta, \dot{\mathbf p}] \in \mathbb R^{2N+4}$
    (2.35). We pick a bent, moving state from joint coordinates (2.36)–(2.37): joint angles
    on a travelling wave $\phi_i = 0.5\sin(-(i-1)\,0.6)$ rad, their rates, a head angle
    $\theta_N = 0.1$ rad and a CM velocity $\dot{\mathbf p} = (0.1, 0.02)$ m/s.
    """),
    code(r"""
    N = 10
    robot = js.SnakeRobot(
        n_links=N, half_length=0.07, mass=1.0, friction=js.ViscousFriction(ct=1.0, cn=10.0)
    )
    i = np.arange(N - 1)
    phi = 0.5 * np.sin(-0.6 * i)
    phi_dot = 0.5 * 2.0 * np.cos(-0.6 * i)
    z0 = np.concatenate([phi, [0.1], [0.0, 0.0], phi_dot, [0.0], [0.1, 0.02]])
    x = js.from_joint_coordinates(robot, z0)  # theta = H phi_bar, (2.37)
    theta, p, theta_dot, p_dot = split_state(robot, x)
    print("state size 2N+4 =", x.shape[0])
    print("theta (rad):     ", np.asarray(theta))
    print("theta_dot (rad/s):", np.asarray(theta_dot))
    print("joint angles D theta = phi (2.1), error:", np.max(np.abs(difference_matrix(N) @ theta - phi)))
    """),
    md(r"""
    ## Kinematics: positions, velocities, heading, forward velocity

    Link CM positions (2.11), $\mathbf X = -l\mathbf K^T\cos\theta + \mathbf e p_x$,
    and velocities (2.12), $\dot{\mathbf X} = l\mathbf K^T\mathbf S_\theta\dot\theta +
    \mathbf e\dot p_x$. The same velocities row by row with the vectors $\sigma_i$ of
    (2.13)–(2.14) must agree. The mean of the link positions is the CM $\mathbf p$.
    """),
    code(r"""
    X, Y = js.link_positions(robot, x)
    X_dot, Y_dot = js.link_velocities(robot, x)
    X_dot_s, Y_dot_s = link_velocities_sigma(robot, x)
    print("X (m):", np.asarray(X))
    print("Y (m):", np.asarray(Y))
    print("mean of link positions - p:", np.asarray([X.mean(), Y.mean()]) - np.asarray(p))
    print("X_dot (m/s):", np.asarray(X_dot))
    print("Y_dot (m/s):", np.asarray(Y_dot))
    err = max(np.max(np.abs(X_dot - X_dot_s)), np.max(np.abs(Y_dot - Y_dot_s)))
    print(f"(2.12) against (2.13)-(2.14): max difference {err:.1e} m/s")

    # The link velocities are the time derivative of the positions along x_dot = F(x, u).
    x_dot = js.dynamics(robot, x, jnp.zeros(N - 1))
    _, dXY = jax.jvp(lambda s: jnp.stack(js.link_positions(robot, s)), (x,), (x_dot,))
    print(f"d/dt (2.11) against (2.12): max difference {np.max(np.abs(dXY - jnp.stack([X_dot, Y_dot]))):.1e} m/s")

    theta_bar = js.heading(robot, x)
    v_t = js.forward_velocity(robot, x)
    print(f"heading (2.2): {float(theta_bar):.4f} rad = mean(theta) = {float(np.mean(theta)):.4f}")
    print(f"forward velocity (2.5): {float(v_t):.4f} m/s")
    """),
    md(r"""
    ## Friction forces of each law

    `friction_forces` evaluates (2.16) with the robot's own law: viscous friction
    (2.22)–(2.25) — isotropic (2.20)–(2.21) when $c_t = c_n$ —, Coulomb friction
    (2.17)–(2.19), exactly or with $\mathrm{sgn}(v)$ smoothed to $\tanh(v/\varepsilon)$,
    and, beyond the book, Coulomb friction that differs forward and backward along the
    link (`DirectionalCoulombFriction`, belly scales). The net force
    $\sum_i \mathbf f_{R,i} = Nm\ddot{\mathbf p}$ (2.33b) is what moves the CM.
    """),
    code(r"""
    laws = {
        "viscous, ct=1, cn=10 N s/m": js.ViscousFriction(ct=1.0, cn=10.0),
        "isotropic viscous, c=5.5 N s/m": js.ViscousFriction(ct=5.5, cn=5.5),
        "Coulomb, mu_t=0.1, mu_n=0.5": js.CoulombFriction(mu_t=0.1, mu_n=0.5),
        "Coulomb, smoothing 0.01 m/s": js.CoulombFriction(mu_t=0.1, mu_n=0.5, smoothing=0.01),
        "directional Coulomb, mu_f=0.05, mu_b=0.2": js.DirectionalCoulombFriction(
            mu_forward=0.05, mu_backward=0.2, mu_normal=0.5
        ),
    }
    robots = {name: js.SnakeRobot(N, 0.07, 1.0, law) for name, law in laws.items()}
    for name, r in robots.items():
        f_x, f_y = js.friction_forces(r, x)
        print(f"{name:42s} net force ({float(f_x.sum()):+.4f}, {float(f_y.sum()):+.4f}) N")

    # Isotropic viscous friction: the net force is -c N p_dot, whatever the body does.
    f_x, f_y = js.friction_forces(robots["isotropic viscous, c=5.5 N s/m"], x)
    print("isotropic: net force + c N p_dot =", np.asarray([f_x.sum(), f_y.sum()]) + 5.5 * N * np.asarray(p_dot))
    """),
    code(r"""
    fig = jsplot.new_figure(figsize=(11, 6.2))
    axes = fig.subplots(2, 3).ravel()
    for ax, (name, r) in zip(axes, robots.items(), strict=False):
        # link CM velocities (2.12) in grey, 0.1 s of motion long
        ax.quiver(X, Y, 0.1 * X_dot, 0.1 * Y_dot, angles="xy", scale_units="xy", scale=1.0,
                  color="0.55", width=0.004)
        jsplot.draw_snake(ax, r, x, friction_arrows=True)
        f_x, f_y = js.friction_forces(r, x)
        ax.set_aspect("equal")
        ax.set_title(f"{name}\nnet force ({float(f_x.sum()):.2f}, {float(f_y.sum()):.2f}) N", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    axes[-1].axis("off")
    axes[-1].text(
        0.0, 0.5,
        "Red arrows: friction force on each link (2.16),\n"
        "scaled per panel so the largest is 0.8 link lengths.\n"
        "Grey arrows: link CM velocities (2.12), times 0.1 s.\n"
        "Filled dot: head (link N); cross and black arrow:\nCM and heading (2.2).",
        va="center",
    )
    fig.suptitle("The robot in the chosen state, with the ground friction forces of five laws")
    fig
    """),
    md(r"""
    ## The dynamics in link angles

    $\mathbf M_\theta = J\mathbf I + ml^2\mathbf S_\theta\mathbf V\mathbf S_\theta +
    ml^2\mathbf C_\theta\mathbf V\mathbf C_\theta$ (2.34a) is symmetric positive definite;
    $\mathbf W$ (2.34b) is antisymmetric. The model (2.33)–(2.35),
    $\mathbf M_\theta\ddot\theta + \mathbf W\dot\theta^2 - l\mathbf S_\theta\mathbf K
    \mathbf f_{R,x} + l\mathbf C_\theta\mathbf K\mathbf f_{R,y} = \mathbf D^T\mathbf u$,
    $Nm\ddot{\mathbf p} = \mathbf E^T\mathbf f_R$, is evaluated below with joint torques
    $u_i = 0.05\cos i$ N m, and the joint constraint forces (2.32) with it.
    """),
    code(r"""
    M = mass_matrix(robot, theta)
    W = coriolis_matrix(robot, theta)
    eig = np.linalg.eigvalsh(np.asarray(M))
    print(f"M_theta: symmetric to {np.max(np.abs(M - M.T)):.1e}, eigenvalues in [{eig.min():.3e}, {eig.max():.3e}] kg m^2")
    print(f"W: antisymmetric to {np.max(np.abs(W + W.T)):.1e}")

    fig = jsplot.new_figure(figsize=(10, 4))
    for ax, (name, A, cmap) in zip(fig.subplots(1, 2), [(r"$M_\theta$ (2.34a)", M, "viridis"), ("$W$ (2.34b)", W, "RdBu_r")], strict=True):
        lim = float(np.max(np.abs(A)))
        image = ax.imshow(np.asarray(A), cmap=cmap, vmin=-lim if cmap == "RdBu_r" else None, vmax=lim)
        fig.colorbar(image, ax=ax, label="kg m$^2$")
        ax.set_title(name)
        ax.set_xlabel("column (link)")
        ax.set_ylabel("row (link)")
    fig
    """),
    code(r"""
    u = 0.05 * jnp.cos(jnp.arange(N - 1.0))
    x_dot = js.dynamics(robot, x, u)
    theta_ddot, p_ddot = x_dot[N + 2 : 2 * N + 2], x_dot[2 * N + 2 :]
    print("theta_ddot (rad/s^2):", np.asarray(theta_ddot))
    print("p_ddot (m/s^2):      ", np.asarray(p_ddot))
    f_x, f_y = js.friction_forces(robot, x)
    print("N m p_ddot - sum f_R (2.29):", np.asarray(N * robot.mass * p_ddot - jnp.stack([f_x.sum(), f_y.sum()])))
    h_x, h_y = js.constraint_forces(robot, x, u)
    print("h_x (N):", np.asarray(h_x))
    print("h_y (N):", np.asarray(h_y))
    """),
    md(r"""
    The constraint forces of (2.32) close each link's force balance (2.26)–(2.27),
    $m\ddot x_i = f_{R,x,i} + h_{x,i} - h_{x,i-1}$ (with $h_0 = h_N = 0$), where the link
    accelerations $\ddot x_i$ are the time derivative of (2.12) along the model (a
    Jacobian–vector product), and its torque balance (2.30),
    $J\ddot\theta_i = u_i - u_{i-1} - l\sin\theta_i(h_{x,i} + h_{x,i-1})
    + l\cos\theta_i(h_{y,i} + h_{y,i-1})$.
    """),
    code(r"""
    def link_velocity_stack(state):
        return jnp.stack(js.link_velocities(robot, state))

    _, link_acc = jax.jvp(link_velocity_stack, (x,), (x_dot,))
    difference = lambda h: jnp.concatenate([h, jnp.zeros(1)]) - jnp.concatenate([jnp.zeros(1), h])
    total = lambda h: jnp.concatenate([h, jnp.zeros(1)]) + jnp.concatenate([jnp.zeros(1), h])
    m, l, J = robot.mass, robot.half_length, robot.inertia
    balance_x = m * link_acc[0] - f_x - difference(h_x)
    balance_y = m * link_acc[1] - f_y - difference(h_y)
    torque = J * theta_ddot - difference(u) + l * jnp.sin(theta) * total(h_x) - l * jnp.cos(theta) * total(h_y)
    print(f"force balance (2.26) of every link: max residual {max(np.max(np.abs(balance_x)), np.max(np.abs(balance_y))):.1e} N")
    print(f"torque balance (2.30) of every link: max residual {np.max(np.abs(torque)):.1e} N m")
    """),
    md(r"""
    ## Joint coordinates and the model in them

    With $\mathbf q_\phi = [\bar\phi, \mathbf p]$, $\bar\phi = [\phi_1, \dots,
    \phi_{N-1}, \theta_N]$ and $\theta = \mathbf H\bar\phi$ (2.36)–(2.37), the model reads
    $\bar{\mathbf M}\ddot{\mathbf q}_\phi + \bar{\mathbf W} + \bar{\mathbf G}\mathbf f_R =
    \bar{\mathbf B}\mathbf u$ (2.39)–(2.40). The accelerations of `dynamics` must satisfy
    it. Partitioned into actuated $\mathbf q_a = \phi$ and unactuated
    $\mathbf q_u = [\theta_N, \mathbf p]$ coordinates (2.41), the linearising controller
    (2.44) chooses $\mathbf u$ so that $\ddot{\mathbf q}_a = \bar{\mathbf u}$ (2.45a), and
    the closed loop is the control-affine system
    $\dot{\mathbf z} = \mathbf f(\mathbf z) + \mathbf g(\mathbf z)\bar{\mathbf u}$
    (2.46)–(2.48).
    """),
    code(r"""
    z = js.to_joint_coordinates(robot, x)
    print(f"round trip x -> z -> x: max error {np.max(np.abs(js.from_joint_coordinates(robot, z) - x)):.1e}")
    M_bar, W_bar, G_bar, B_bar = js.joint_space_model(robot, z)
    print("shapes: M_bar", M_bar.shape, " W_bar", W_bar.shape, " G_bar", G_bar.shape, " B_bar", B_bar.shape)

    # z is linear in x, so the joint-space accelerations are z of x_dot's second half.
    z_dot = js.to_joint_coordinates(robot, x_dot)
    q_ddot = z_dot[N + 2 :]
    f_R = jnp.concatenate([f_x, f_y])
    residual = M_bar @ q_ddot + W_bar + G_bar @ f_R - B_bar @ u
    print(f"(2.39) with the accelerations of (2.35): max residual {np.max(np.abs(residual)):.1e}")
    """),
    code(r"""
    u_bar = jnp.linspace(-1.0, 1.0, N - 1)  # the new input: wanted joint accelerations (rad/s^2)
    u_lin = js.linearising_torque(robot, z, u_bar)  # (2.44)
    phi_ddot = difference_matrix(N) @ js.dynamics(robot, x, u_lin)[N + 2 : 2 * N + 2]
    print("torques of (2.44) (N m):", np.asarray(u_lin))
    print(f"phi_ddot - u_bar under (2.44): max {np.max(np.abs(phi_ddot - u_bar)):.1e} rad/s^2")

    f, g = js.control_affine(robot, z)  # (2.47)-(2.48)
    z_dot_lin = js.to_joint_coordinates(robot, js.dynamics(robot, x, u_lin))
    print(f"f + g u_bar against the model under (2.44): max difference {np.max(np.abs(f + g @ u_bar - z_dot_lin)):.1e}")

    x_dot_fast, u_fast = js.linearised_dynamics(robot, x, u_bar)  # the same without a solve
    print(f"linearised_dynamics against dynamics(x, (2.44)): {np.max(np.abs(x_dot_fast - js.dynamics(robot, x, u_lin))):.1e}")
    """),
    md(r"""
    ## Isotropic friction cannot propel the robot

    Under isotropic viscous friction (2.20)–(2.21) the net friction force is
    $\sum_i \mathbf f_{R,i} = -c\sum_i \dot{\mathbf p}_i = -cN\dot{\mathbf p}$, so (2.33b)
    gives $\ddot{\mathbf p} = -(c/m)\dot{\mathbf p}$: started at rest, the CM never moves,
    whatever the joints do. With $c_n > c_t$ the same gait — lateral undulation
    $\phi_{i,\mathrm{ref}} = \alpha\sin(\omega t + (i-1)\delta)$, $\alpha$ = 0.5 rad,
    $\omega$ = 2 rad/s, $\delta$ = 0.5 rad, tracked by the linearising PD controller —
    propels the robot. The isotropic coefficient $c = (c_t + c_n)/2$ = 5.5 N s/m.
    """),
    code(r"""
    gait = js.LateralUndulation(amplitude=0.5, angular_frequency=2.0, phase_shift=0.5)
    controller = js.LinearisingPD(kp=20.0, kd=5.0)
    ts = jnp.linspace(0.0, T_ROLLOUT, N_SAVE)
    robot_iso = robots["isotropic viscous, c=5.5 N s/m"]
    rollout_iso = js.simulate(robot_iso, gait, controller, T_ROLLOUT, ts=ts)
    rollout = js.simulate(robot, gait, controller, T_ROLLOUT, ts=ts)
    print(f"isotropic:   max |p| over the rollout = {float(jnp.max(jnp.abs(rollout_iso.position))):.1e} m")
    print(f"anisotropic: CM travelled {float(jnp.linalg.norm(rollout.position[-1])):.3f} m, "
          f"average forward velocity over the last two periods {float(rollout.average_forward_velocity(periods=2)):.4f} m/s")
    """),
    code(r"""
    fig = jsplot.new_figure(figsize=(11, 3.8))
    ax_path, ax_x = fig.subplots(1, 2, width_ratios=[1.6, 1])
    for tr, name, colour in [(rollout, "anisotropic, $c_n/c_t$ = 10", "tab:blue"), (rollout_iso, "isotropic, $c_t = c_n$", "tab:red")]:
        X_links, Y_links = tr.link_positions()
        ax_path.plot(tr.position[:, 0], tr.position[:, 1], color=colour, label=f"CM, {name}")
        ax_path.plot(X_links[:, -1], Y_links[:, -1], color=colour, lw=0.6, alpha=0.5, label=f"head, {name}")
        ax_x.plot(tr.ts, tr.position[:, 0], color=colour, label=name)
    for k in np.linspace(0, N_SAVE - 1, 4).astype(int):
        jsplot.draw_snake(ax_path, robot, rollout.x[k], alpha=0.6, show_heading=False)
    jsplot.draw_snake(ax_path, robot_iso, rollout_iso.x[-1], color="tab:red", alpha=0.6, show_heading=False)
    ax_path.set_aspect("equal")
    ax_path.set(xlabel="x (m)", ylabel="y (m)", title="CM and head paths, robot at four instants")
    ax_path.legend(fontsize=7, loc="upper left")
    ax_x.set(xlabel="t (s)", ylabel="$p_x$ (m)", title="CM position along x")
    ax_x.legend(fontsize=8)
    fig
    """),
    md(r"""
    ## The linearising controller makes $\ddot\phi = \bar{\mathbf u}$

    `LinearisingPD` sets $\bar{\mathbf u} = \ddot\phi_{ref} + k_d(\dot\phi_{ref} -
    \dot\phi) + k_p(\phi_{ref} - \phi)$ and applies the torques (2.44). At every saved
    state of the rollout we recompute $\bar{\mathbf u}$ and the torques of (2.44), feed the
    rollout's torques to the model (2.35) and compare the resulting joint accelerations
    $\ddot\phi = \mathbf D\ddot\theta$ with $\bar{\mathbf u}$. The tracking error then obeys
    $\ddot e + k_d\dot e + k_p e = 0$ and decays from the straight initial shape.
    """),
    code(r"""
    D = difference_matrix(N)


    @jax.jit
    def check(t, state, u_saved):
        reference = gait.reference(t, robot, state)
        u_bar = controller.joint_acceleration(robot, state, reference)
        torques = js.linearising_torque(robot, js.to_joint_coordinates(robot, state), u_bar)
        phi_ddot = D @ js.dynamics(robot, state, u_saved)[N + 2 : 2 * N + 2]
        return jnp.max(jnp.abs(phi_ddot - u_bar)), jnp.max(jnp.abs(torques - u_saved)), jnp.max(jnp.abs(u_bar))


    acc_err, torque_err, u_bar_max = jax.vmap(check)(rollout.ts, rollout.x, rollout.u)
    print(f"max |phi_ddot - u_bar| over {N_SAVE} states: {float(acc_err.max()):.2e} rad/s^2 "
          f"(|u_bar| up to {float(u_bar_max.max()):.2f} rad/s^2)")
    print(f"max |u_rollout - u(2.44)|: {float(torque_err.max()):.2e} N m")
    """),
    code(r"""
    jsplot.plot_joint_tracking(rollout, gait)
    """),
    code(r"""
    jsplot.plot_torques_and_power(rollout)
    """),
]


# ---------------------------------------------------------------------------------------
# 02 Gait maps
# ---------------------------------------------------------------------------------------

GAIT_MAPS = [
    md(r"""
    # Gait maps: speed and cost of transport over gait and friction parameters

    How fast does lateral undulation,
    $\phi_{i,\mathrm{ref}}(t) = \alpha\sin(\omega t + (i-1)\delta)$, move the robot, and at
    what cost? This notebook maps, with `jaxsnake.grid_sweep` (the rollouts of a grid
    integrated side by side in one compiled batch):

    1. the average forward velocity — the CM displacement along the heading $\bar\theta$
       (2.2) per time, the time average of $\bar v_t$ (2.5) — and the cost of transport
       (absolute actuator energy per weight and distance) over the amplitude $\alpha$ and
       the phase shift $\delta$;
    2. the same over the viscous friction coefficients $c_t$, $c_n$ of (2.22)–(2.25):
       the robot goes forward only when $c_n > c_t$, stands still under isotropic friction
       (2.20)–(2.21), and goes *backward* when $c_n < c_t$;
    3. Coulomb friction (2.17)–(2.19) against viscous friction, and the smoothed Coulomb
       law, $\mathrm{sgn}(v) \to \tanh(v/\varepsilon)$, against the exact one as
       $\varepsilon \to 0$.

    The robot is the book's kind: N = 10 links, $l$ = 0.07 m, $m$ = 1 kg, started at rest
    and straight, its joints driven by the linearising controller (2.44) with PD gains
    $k_p$ = 20 s⁻², $k_d$ = 5 s⁻¹. Measures are averaged over the end of each rollout, after
    the start-up transient.
    """),
    code(FIRST_CELL),
    code(r"""
    import os

    # Quick mode (JAXSNAKE_NOTEBOOK_QUICK=1): coarser grids and shorter rollouts.
    QUICK = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK") == "1"
    T1 = 8.0 if QUICK else 20.0  # rollout horizon (s)
    WINDOW = 3.0 if QUICK else 10.0  # averaging window at the end (s)
    N_GRID = 4 if QUICK else 16  # grid points per gait parameter
    N_LINE = 16 if QUICK else 64  # points of the c_n / c_t line
    N_FRICTION = 4 if QUICK else 8  # grid points per friction coefficient
    N_AMPLITUDE = 16  # amplitudes compared under Coulomb and viscous friction
    CHUNK = 16 if QUICK else 64  # rollouts per batched solve (one compilation serves all)
    SMOOTHING = [1e-1, 1e-2, 1e-3] if QUICK else [1e-1, 3e-2, 1e-2, 3e-3, 1e-3]
    """),
    code(r"""
    %matplotlib inline
    import time
    import warnings

    import diffrax
    import jax.numpy as jnp
    import matplotlib
    import numpy as np

    import jaxsnake as js
    import jaxsnake.plot as jsplot

    matplotlib.rcParams["figure.dpi"] = 80
    # tqdm's notebook progress bars need ipywidgets; the sweeps here show no progress bar.
    warnings.filterwarnings("ignore", message="IProgress not found")

    robot = js.SnakeRobot(
        n_links=10, half_length=0.07, mass=1.0, friction=js.ViscousFriction(ct=1.0, cn=10.0)
    )
    gait = js.LateralUndulation(amplitude=0.5, angular_frequency=2.0, phase_shift=0.5)
    controller = js.LinearisingPD(kp=20.0, kd=5.0)
    """),
    md(r"""
    ## Amplitude and phase shift

    A grid over $\alpha \in [0.1, 1.0]$ rad and $\delta \in [0.1, 1.5]$ rad at
    $\omega$ = 2 rad/s, with $c_t$ = 1, $c_n$ = 10 N s/m.
    """),
    code(r"""
    grid = {
        "amplitude": np.linspace(0.1, 1.0, N_GRID),
        "phase_shift": np.linspace(0.1, 1.5, N_GRID),
    }
    start = time.perf_counter()
    gait_map = js.grid_sweep(robot, gait, controller, T1, grid=grid, window=WINDOW, chunk_size=CHUNK)
    print(f"{gait_map['success'].size} rollouts in {time.perf_counter() - start:.1f} s, "
          f"all succeeded: {bool(gait_map['success'].all())}")
    best = gait_map["average_forward_velocity"].argmax(...)
    print(f"fastest: {float(gait_map['average_forward_velocity'][best]):.3f} m/s at "
          f"amplitude {float(gait_map.amplitude[best['amplitude']]):.2f} rad, "
          f"phase shift {float(gait_map.phase_shift[best['phase_shift']]):.2f} rad")
    """),
    code(r"""
    fig = jsplot.new_figure(figsize=(12, 4.8))
    ax_v, ax_c = fig.subplots(1, 2)
    jsplot.plot_sweep_heatmap(gait_map, "average_forward_velocity", ax=ax_v)
    jsplot.plot_sweep_heatmap(gait_map, "cost_of_transport", ax=ax_c)
    # The cost of transport spans decades (it diverges where the robot barely moves).
    cot = gait_map["cost_of_transport"].values
    ax_c.collections[0].set_norm(matplotlib.colors.LogNorm(np.nanmin(cot), np.nanmax(cot)))
    fig
    """),
    md(r"""
    The speed peaks at an intermediate amplitude and phase shift; at large amplitudes and
    small phase shifts the body coils and the robot even drifts backwards. The cost of
    transport is lowest at small amplitudes, where the robot is slow, and largest where it
    hardly moves. Along the line $\delta \approx 0.5$ rad of the map:
    """),
    code(r"""
    fig = jsplot.new_figure(figsize=(12, 3.8))
    axes = fig.subplots(1, 3)
    k = int(np.argmin(np.abs(gait_map.phase_shift.values - 0.5)))
    line = gait_map.isel(phase_shift=slice(k, k + 1))
    for ax, variable in zip(axes, ["average_forward_velocity", "mean_power", "cost_of_transport"], strict=True):
        jsplot.plot_sweep_line(line, variable, x="amplitude", ax=ax)
    fig
    """),
    md(r"""
    ## Friction anisotropy

    The ratio $c_n/c_t$ from 0.1 to 100 at $c_t$ = 1 N s/m, with the gait above
    ($\alpha$ = 0.5 rad, $\delta$ = 0.5 rad), then a grid over both coefficients. At
    $c_n = c_t$ the net friction force is $-cN\dot{\mathbf p}$ and the robot, started at
    rest, does not move at all (Sect. 2.5.3).
    """),
    code(r"""
    anisotropy = js.grid_sweep(
        robot, gait, controller, T1, grid={"cn": np.logspace(-1, 2, N_LINE)}, window=WINDOW, chunk_size=CHUNK
    )
    v = anisotropy["average_forward_velocity"]
    iso = int(np.argmin(np.abs(np.log(anisotropy.cn.values))))
    print(f"at cn/ct = {float(anisotropy.cn[iso]):.3f}: {float(v[iso]):+.2e} m/s;  "
          f"at cn/ct = 0.1: {float(v[0]):+.3f} m/s;  at cn/ct = 100: {float(v[-1]):+.3f} m/s")

    fig = jsplot.new_figure(figsize=(12, 3.8))
    axes = fig.subplots(1, 2)
    jsplot.plot_sweep_line(anisotropy, "average_forward_velocity", ax=axes[0])
    jsplot.plot_sweep_line(anisotropy, "cost_of_transport", ax=axes[1])
    for ax in axes:
        ax.set_xscale("log")
        ax.axvline(1.0, color="0.5", ls=":", lw=1)
        ax.set_xlabel("$c_n / c_t$ (with $c_t$ = 1 N s/m)")
    axes[0].axhline(0.0, color="0.5", lw=0.8)
    # At c_n = c_t the robot does not move, so its cost of transport is unbounded.
    axes[1].set(yscale="log", ylim=(0.05, 20))
    axes[1].annotate("unbounded at $c_n = c_t$", (1.0, 20), xytext=(1.3, 8), fontsize=8)
    fig
    """),
    code(r"""
    coefficients = np.logspace(-0.5, 1.5, N_FRICTION)
    friction_map = js.grid_sweep(
        robot, gait, controller, T1, grid={"ct": coefficients, "cn": coefficients}, window=WINDOW, chunk_size=CHUNK
    )
    fig = jsplot.plot_sweep_heatmap(friction_map, "average_forward_velocity", x="ct", y="cn")
    ax = fig.axes[0]
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.plot(coefficients, coefficients, color="k", ls=":", lw=1, label="isotropic, $c_n = c_t$")
    ax.legend(loc="lower right", fontsize=8)
    fig
    """),
    md(r"""
    The map is nearly constant along lines of constant ratio $c_n/c_t$ (parallel to the
    dotted diagonal): with the joints driven kinematically, the ratio of the friction
    coefficients, more than their size, sets the speed. Above the diagonal the robot goes
    forward (towards its head), below it backward.

    ## Coulomb against viscous friction

    Coulomb friction (2.17) with $\mu_t$ = 0.1, $\mu_n$ = 0.5 on the same robot, with the
    sign function smoothed to $\tanh(v/\varepsilon)$, $\varepsilon$ = 0.01 m/s, against
    the viscous law over the amplitude. `jaxsnake` picks the implicit `Kvaerno5` for
    smoothed Coulomb friction (its slope $mg\mu/\varepsilon$ near zero velocity can make
    the problem stiff); under the linearising controller and at these $\varepsilon$ the
    explicit `Tsit5` takes fewer steps, so we pass it.
    """),
    code(r"""
    coulomb_robot = js.SnakeRobot(10, 0.07, 1.0, js.CoulombFriction(mu_t=0.1, mu_n=0.5, smoothing=0.01))
    amplitudes = {"amplitude": np.linspace(0.1, 1.0, N_AMPLITUDE)}
    by_law = {
        "viscous, $c_t$ = 1, $c_n$ = 10 N s/m": js.grid_sweep(
            robot, gait, controller, T1, grid=amplitudes, window=WINDOW, chunk_size=CHUNK
        ),
        r"Coulomb, $\mu_t$ = 0.1, $\mu_n$ = 0.5, $\varepsilon$ = 0.01 m/s": js.grid_sweep(
            coulomb_robot, gait, controller, T1, grid=amplitudes, window=WINDOW, chunk_size=CHUNK,
            solver=diffrax.Tsit5(),
        ),
    }
    fig = jsplot.new_figure(figsize=(12, 3.8))
    axes = fig.subplots(1, 3)
    for (name, data), marker in zip(by_law.items(), "os", strict=True):
        for ax, variable in zip(axes, ["average_forward_velocity", "mean_power", "cost_of_transport"], strict=True):
            ax.plot(data.amplitude, data[variable], marker=marker, ms=4, label=name)
    for ax, label in zip(axes, ["average forward velocity (m/s)", "mean actuator power (W)", "cost of transport"], strict=True):
        ax.set(xlabel="amplitude (rad)", ylabel=label, title=label.split(" (")[0].capitalize())
        ax.grid(alpha=0.3)
    axes[2].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig
    """),
    md(r"""
    Coulomb friction does not vanish at low speed. Every link that slides along itself
    pays the full tangential force $\mu_t mg$, while the forward push comes from the normal
    force $\mu_n mg$ on links at an angle to the direction of travel, which grows with the
    amplitude. Below an amplitude of about 0.25 rad the push cannot overcome the drag and
    the robot hardly moves, so its cost of transport soars; above it the robot is faster
    than under this viscous law, at a higher power. Viscous friction, which scales with the
    speed in both directions, has no such threshold.

    ## Smoothed against exact Coulomb friction

    A short rollout of one gait period ($2\pi/\omega$ = 3.14 s) from rest, for several
    smoothing scales $\varepsilon$ and with the exact sign function. The exact law is
    discontinuous wherever a link's tangential or normal velocity changes sign, and the
    adaptive step-size controller must shrink the step at every such crossing: at the
    default tolerances ($r_{tol} = 10^{-6}$) it does not finish within the step budget, so
    it is run at looser tolerances. Smoothing removes the discontinuity and the speed
    converges as $\varepsilon \to 0$.
    """),
    code(r"""
    period = 2 * np.pi / 2.0
    ts_short = jnp.linspace(0.0, period, 101)


    def run(friction, **options):
        return js.simulate(js.SnakeRobot(10, 0.07, 1.0, friction), gait, controller, period, ts=ts_short, **options)


    smoothed = {}
    for eps in SMOOTHING:
        smoothed[eps] = run(js.CoulombFriction(0.1, 0.5, smoothing=eps), solver=diffrax.Tsit5())
    exact_runs = {1e-4: run(js.CoulombFriction(0.1, 0.5), rtol=1e-4, atol=1e-6)}
    if not QUICK:
        exact_runs[1e-5] = run(js.CoulombFriction(0.1, 0.5), rtol=1e-5, atol=1e-7, max_steps=400_000)

    speed = lambda tr: float(jnp.linalg.norm(tr.position[-1] - tr.position[0]) / period)
    v_exact = speed(exact_runs[min(exact_runs)])  # the tightest tolerance as the reference
    print(f"{'friction':32s} {'rtol':>7s} {'steps':>8s} {'speed (m/s)':>12s} {'vs exact':>10s}")
    for eps, tr in smoothed.items():
        v, label = speed(tr), f"smoothed, eps = {eps:g} m/s"
        print(f"{label:32s} {1e-6:7.0e} {int(tr.num_steps):8d} {v:12.5f} {v - v_exact:+10.2e}")
    for rtol, tr in exact_runs.items():
        print(f"{'exact sign':32s} {rtol:7.0e} {int(tr.num_steps):8d} {speed(tr):12.5f}")
    if not QUICK:  # the exact law at the default tolerances; sweep reports a failure, not raise
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            default = js.sweep(js.SnakeRobot(10, 0.07, 1.0, js.CoulombFriction(0.1, 0.5)), gait, controller, period, ts=ts_short)
        print(f"{'exact sign':32s} {1e-6:7.0e} {int(default.num_steps[0]):8d}   reached t1: {bool(default.success[0])}")
    """),
    code(r"""
    fig = jsplot.new_figure(figsize=(12, 4))
    ax_conv, ax_steps, ax_path = fig.subplots(1, 3)
    eps = np.array(list(smoothed))
    errors = np.array([abs(speed(tr) - v_exact) for tr in smoothed.values()])
    ax_conv.loglog(eps, errors, "o-", label="|v(ε) − v(exact)|")
    ax_conv.loglog(eps, errors[-1] * eps / eps[-1], "k:", lw=1, label="∝ ε")
    ax_conv.set(xlabel="smoothing ε (m/s)", ylabel="speed difference (m/s)",
                title="Convergence of the speed over one period")
    ax_conv.legend(fontsize=8)
    names = [f"ε={e:g}" for e in eps] + [f"exact\n{r:.0e}" for r in exact_runs]
    steps = [int(tr.num_steps) for tr in [*smoothed.values(), *exact_runs.values()]]
    ax_steps.bar(range(len(steps)), steps, color=["tab:blue"] * len(smoothed) + ["tab:red"] * len(exact_runs))
    ax_steps.set_xticks(range(len(steps)), names, fontsize=7)
    ax_steps.set(yscale="log", ylabel="solver steps (accepted + rejected)",
                 title="Solver steps for one period\n(blue: Tsit5, rtol 1e-6; red: exact, at rtol)")
    for (e, tr), colour in zip(smoothed.items(), matplotlib.colormaps["viridis"](np.linspace(0, 0.85, len(smoothed))), strict=True):
        ax_path.plot(tr.position[:, 0], tr.position[:, 1], color=colour, label=f"ε = {e:g} m/s")
    exact = exact_runs[min(exact_runs)]
    ax_path.plot(exact.position[:, 0], exact.position[:, 1], "r--", label="exact")
    ax_path.set(xlabel="x (m)", ylabel="y (m)", title="CM path over one period")
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.legend(fontsize=7)
    fig
    """),
]


# ---------------------------------------------------------------------------------------
# 03 Gait optimisation
# ---------------------------------------------------------------------------------------

GAIT_OPTIMISATION = [
    md(r"""
    # Gait optimisation with gradients through the rollout, against CMA-ES

    The two benchmark problems of `jaxsnake.optimise.benchmark_problem`: a robot of
    N = 10 links ($l$ = 0.07 m, $m$ = 1 kg) on viscous friction $c_t$ = 1, $c_n$ = 10 N s/m
    (2.22)–(2.25), its joints driven by the linearising PD controller (2.44)
    ($k_p$ = 20 s⁻², $k_d$ = 5 s⁻¹), started at rest and straight. Maximise the average
    speed of the CM, $v = |\mathbf p(20) - \mathbf p(10)| / (10\ \mathrm{s})$, subject to a
    mean absolute actuator power $\bar P = \frac1{10}\int_{10}^{20}\sum_i|u_i\dot\phi_i|\,dt
    \le$ 1 W:

    - **G3**: lateral undulation $\phi_{i,\mathrm{ref}} = \alpha\sin(\omega t +
      (i-1)\delta)$, three parameters $(\alpha, \omega, \delta)$ within bounds;
    - **G19**: one sinusoid per joint, $\phi_{i,\mathrm{ref}} = a_i\sin(\omega t +
      \psi_i)$: 9 amplitudes, 9 phases and one frequency.

    `jaxsnake.optimise_gait` differentiates the whole closed-loop rollout of the model
    (2.35) with respect to the gait's parameters (reverse mode through the Diffrax solve)
    and steps with an optax optimiser; the power limit is handled by an augmented
    Lagrangian and the bounds by reparameterisation. We compare it with CMA-ES (the `cma`
    package), a gradient-free evolution strategy, on the same objective and constraint,
    evaluating each of its populations as one batch with `jaxsnake.sweep`. Both start from
    the benchmark's initial gait. Finally the best gait is animated.
    """),
    code(FIRST_CELL),
    code(r"""
    import os

    # Quick mode (JAXSNAKE_NOTEBOOK_QUICK=1): few gradient steps, few CMA-ES generations.
    QUICK = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK") == "1"
    STEPS = {"G3": 12, "G19": 10} if QUICK else {"G3": 60, "G19": 100}  # gradient steps
    GENERATIONS = {"G3": 4, "G19": 4} if QUICK else {"G3": 40, "G19": 80}  # CMA-ES generations
    FRAMES = 12 if QUICK else 64  # frames of the animation
    """),
    code(r"""
    %matplotlib inline
    import tempfile
    import time
    import warnings

    import cma
    import jax.numpy as jnp
    import matplotlib
    import numpy as np
    from IPython.display import Image

    import jaxsnake as js
    import jaxsnake.plot as jsplot
    from jaxsnake.optimise import benchmark_problem

    matplotlib.rcParams["figure.dpi"] = 80
    # tqdm's notebook progress bars need ipywidgets; nothing here shows a progress bar.
    warnings.filterwarnings("ignore", message="IProgress not found")
    """),
    md(r"""
    ## The problems

    `benchmark_problem` returns everything `optimise_gait` needs: the robot, the initial
    gait, the controller, the objective, the constraints and the bounds. The initial gait
    ($\alpha$ = 0.5 rad, $\omega$ = 1.5 rad/s, $\delta$ = 0.6 rad) draws slightly more
    than 1 W.
    """),
    code(r"""
    problems = {name: benchmark_problem(name) for name in ("G3", "G19")}
    robot, gait0, controller, objective, constraints, bounds = problems["G3"]
    (power,) = constraints
    print(f"objective:  {objective}")
    print(f"constraint: mean absolute power over [{power.t_start:g}, {power.t_end:g}] s "
          f"at most {float(power.max_power):g} W")
    for name, problem in problems.items():
        print(f"{name}: {type(problem[1]).__name__}, bounds {problem[5]}")
    """),
    md(r"""
    ## Gradient steps with optax

    Each step is one rollout and its reverse-mode pass. The default optimiser is Adam
    with a cosine-decayed learning rate; the result is the best *feasible* iterate.
    (`starts=K` would draw K initial gaits inside the bounds and optimise them together as
    one batch.)
    """),
    code(r"""
    results = {}
    for name, (robot, gait0, controller, objective, constraints, bounds) in problems.items():
        start = time.perf_counter()
        results[name] = js.optimise_gait(
            robot, gait0, controller, objective, constraints=constraints, bounds=bounds, steps=STEPS[name]
        )
        r = results[name]
        print(f"{name}: {STEPS[name]} steps in {time.perf_counter() - start:.1f} s (with compilation); "
              f"best speed {r.objective:.4f} m/s at step {r.best_step}, "
              f"power {r.constraints[0] + 1.0:.4f} W, feasible {bool(r.feasible)}")
    h = results["G3"].history  # its first row is the initial gait
    print(f"initial gait (the same for both): speed {h.objective[0, 0]:.4f} m/s, "
          f"mean power {h.constraints[0, 0, 0] + 1.0:.3f} W")
    g3 = results["G3"].gait
    print(f"G3 optimum: amplitude {float(g3.amplitude):.3f} rad, angular frequency "
          f"{float(g3.angular_frequency):.3f} rad/s, phase shift {float(g3.phase_shift):.3f} rad")
    """),
    md(r"""
    ## CMA-ES on the same problem

    CMA-ES minimises the exact penalty function $-v + \mu\max(0, \bar P/P_{max} - 1)$,
    with $\bar P$ the mean power of `MeanPowerLimit`, $P_{max}$ = 1 W and $\mu$ = 1 m/s,
    several times the limit's Lagrange multiplier, so that its minimiser is the constrained
    optimum; only feasible evaluations count as found. It searches the bounded parameters
    scaled to [0, 1] (`cma`'s boundary transformation) and the free G19 phases in units of
    π rad, from the benchmark's initial gait with an initial step of 0.25, with its default
    population. Each generation is one `jaxsnake.sweep` of the population, and the
    objective and the constraint are the very objects `optimise_gait` used, evaluated on
    each rollout. (`benchmarks/optimisation.py` runs the same comparison with more steps,
    starts and seeds.)
    """),
    code(r"""
    PENALTY = 1.0  # m/s per unit of relative excess power, P / P_max - 1


    def scale(bound, y):
        return bound[0] + (bound[1] - bound[0]) * y


    def encode(name, gait, bounds):
        # CMA-ES coordinates: bounded parameters scaled to [0, 1], free phases in units of pi rad
        unit = lambda key, v: (np.asarray(v) - bounds[key][0]) / (bounds[key][1] - bounds[key][0])
        if name == "G3":
            return np.array([unit(k, getattr(gait, k)) for k in ("amplitude", "angular_frequency", "phase_shift")])
        return np.concatenate([unit("amplitudes", gait.amplitudes), np.asarray(gait.phases) / np.pi,
                               [unit("angular_frequency", gait.angular_frequency)]])


    def decode(name, X, gait0, bounds):
        # a batch of gaits, one per row of X
        if name == "G3":
            return js.LateralUndulation(scale(bounds["amplitude"], X[:, 0]), scale(bounds["angular_frequency"], X[:, 1]),
                                        scale(bounds["phase_shift"], X[:, 2]), gait0.offset)
        n = gait0.amplitudes.shape[0]
        return js.JointGait(scale(bounds["amplitudes"], X[:, :n]), np.pi * X[:, n : 2 * n],
                            scale(bounds["angular_frequency"], X[:, -1]), np.broadcast_to(gait0.offsets, (len(X), n)))


    def cma_es(name, generations, seed=1):
        robot, gait0, controller, objective, constraints, bounds = problems[name]
        (power,) = constraints
        ts = jnp.asarray(sorted(set(objective.times) | set(power.times)))
        x0 = encode(name, gait0, bounds)
        bounded = np.ones(len(x0), bool)
        bounded[9:18] = name != "G19"  # the G19 phases are free
        lower = [0.0 if b else None for b in bounded]
        upper = [1.0 if b else None for b in bounded]
        es = cma.CMAEvolutionStrategy(x0, 0.25, {"bounds": [lower, upper], "seed": seed, "verbose": -9})

        def evaluate(X):  # one sweep of the population: speeds and constraint values
            rollouts = js.sweep(robot, decode(name, X, gait0, bounds), controller, float(ts[-1]), ts=ts)
            return np.asarray(jax.vmap(objective)(rollouts)), np.asarray(jax.vmap(power)(rollouts))

        evaluate(np.tile(x0, (es.popsize, 1)))  # compile before the clock starts
        best, history, start = (-np.inf, None), [], time.perf_counter()
        for _ in range(generations):
            X = np.asarray(es.ask())
            speed, g = evaluate(X)
            es.tell(list(X), list(-speed + PENALTY * np.maximum(g / float(power.max_power), 0.0)))
            feasible = (g <= 0) & np.isfinite(speed)
            if feasible.any() and speed[feasible].max() > best[0]:
                k = np.flatnonzero(feasible)[np.argmax(speed[feasible])]
                best = (float(speed[k]), X[k])
            history.append((len(X), best[0], time.perf_counter() - start))
        return best, np.array(history)


    cma_results = {}
    for name in ("G3", "G19"):
        (speed, x), history = cma_es(name, GENERATIONS[name])
        cma_results[name] = (speed, x, history)
        print(f"{name}: CMA-ES, {GENERATIONS[name]} generations of {int(history[0, 0])} rollouts in "
              f"{history[-1, 2]:.1f} s after compilation; best feasible speed {speed:.4f} m/s")
    """),
    md(r"""
    ## Histories

    The best feasible speed found so far against the number of rollouts (a gradient step
    counts as one rollout, though its reverse pass costs a few more; a CMA-ES generation
    costs one rollout per member of its population) and against the wall-clock time after
    compilation. The thin line is the objective at every gradient iterate, feasible or
    not: the augmented Lagrangian lets the iterates cross the power limit and pulls them
    back.
    """),
    code(r"""
    def best_so_far(values):
        out = np.maximum.accumulate(np.where(np.isfinite(values), values, -np.inf))
        return np.where(np.isfinite(out), out, np.nan)


    fig = jsplot.new_figure(figsize=(12, 7))
    axes = fig.subplots(2, 2)
    for row, name in zip(axes, ("G3", "G19"), strict=True):
        h = results[name].history
        speed = np.where(h.feasible[:, 0], h.objective[:, 0], -np.inf)
        steps = np.arange(1, len(speed) + 1)
        _, _, ch = cma_results[name]
        row[0].plot(steps, h.objective[:, 0], color="tab:blue", lw=0.7, alpha=0.5, label="optax iterates")
        row[0].plot(steps, best_so_far(speed), color="tab:blue", lw=2, label="optax, best feasible")
        row[0].plot(np.cumsum(ch[:, 0]), ch[:, 1], color="tab:orange", lw=2, label="CMA-ES, best feasible")
        row[1].plot(h.wall_time - h.wall_time[0], best_so_far(speed), color="tab:blue", lw=2, label="optax")
        row[1].plot(ch[:, 2], ch[:, 1], color="tab:orange", lw=2, label="CMA-ES")
        row[0].set(xscale="log", xlabel="rollouts", ylabel="speed (m/s)", title=f"{name}: speed at most 1 W, against rollouts")
        row[1].set(xlabel="wall-clock time after compilation (s)", ylabel="best feasible speed (m/s)",
                   title=f"{name}: against time")
        lows = [np.nanmin(best_so_far(speed)), np.nanmin(ch[:, 1])]
        for ax in row:
            ax.set_ylim(bottom=0.95 * min(v for v in lows if np.isfinite(v)))
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="best")
    fig
    """),
    code(r"""
    print(f"{'problem':8s} {'method':8s} {'best feasible speed (m/s)':>26s} {'rollouts':>9s} {'rollouts to 99 %':>17s}")
    for name in ("G3", "G19"):
        h = results[name].history
        optax_curve = best_so_far(np.where(h.feasible[:, 0], h.objective[:, 0], -np.inf))
        cma_speed, _, ch = cma_results[name]
        target = 0.99 * max(results[name].objective, cma_speed)
        for method, curve, rollouts in [("optax", optax_curve, np.arange(1, len(optax_curve) + 1)),
                                        ("CMA-ES", ch[:, 1], np.cumsum(ch[:, 0]))]:
            reached = np.flatnonzero(curve >= target)
            to_target = f"{int(rollouts[reached[0]])}" if reached.size else "not reached"
            print(f"{name:8s} {method:8s} {np.nanmax(curve):26.4f} {int(rollouts[-1]):9d} {to_target:>17s}")
    """),
    md(r"""
    Read the table with the figure: a gradient step needs one rollout and its reverse
    pass, whatever the number of parameters, while CMA-ES must sample a population whose
    size grows with the dimension and learn a covariance matrix from it. With three
    parameters a CMA-ES generation is cheap (a batched forward solve, no reverse pass) and
    it is competitive in wall-clock time; with nineteen it needs many more rollouts to
    approach the gradient's result.

    ## The optimised gaits

    The joint amplitudes and phases of the G19 optimum against those of the G3 optimum
    (lateral undulation: one amplitude, phases in steps of $\delta$), and the mean power
    along both optimisations.
    """),
    code(r"""
    g19 = results["G19"].gait
    n = g19.amplitudes.shape[0]
    joints = np.arange(1, n + 1)
    fig = jsplot.new_figure(figsize=(12, 3.8))
    ax_a, ax_p, ax_g = fig.subplots(1, 3)
    ax_a.plot(joints, np.degrees(np.asarray(g19.amplitudes)), "o-", label="G19")
    ax_a.plot(joints, np.degrees(np.full(n, float(g3.amplitude))), "s--", label="G3")
    ax_a.set(xlabel="joint i (tail → head)", ylabel="amplitude (deg)", title="Joint amplitudes")
    phases = np.unwrap(np.asarray(g19.phases))
    ax_p.plot(joints, np.degrees(phases - phases[0]), "o-", label="G19")
    ax_p.plot(joints, np.degrees(float(g3.phase_shift) * (joints - 1)), "s--", label="G3")
    ax_p.set(xlabel="joint i (tail → head)", ylabel="phase relative to joint 1 (deg)", title="Joint phases")
    for name in ("G3", "G19"):
        ax_g.plot(results[name].history.constraints[:, 0, 0] + 1.0, label=name)
    ax_g.axhline(1.0, color="k", ls=":", label="limit")
    ax_g.set(xlabel="step", ylabel="mean absolute power (W)", title="Power along the optimisation")
    for ax in (ax_a, ax_p, ax_g):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    print(f"G19 optimum: angular frequency {float(g19.angular_frequency):.3f} rad/s; speed "
          f"{results['G19'].objective:.4f} m/s against {results['G3'].objective:.4f} m/s for G3")
    fig
    """),
    md(r"""
    ## The best gait, animated

    A rollout of the best gait `optimise_gait` found, over the 20 s of the problem, from
    rest; the view follows the robot, and the grid spacing is printed in the frame.
    """),
    code(r"""
    best_name = max(results, key=lambda name: results[name].objective if results[name].feasible else -np.inf)
    robot, _, controller, objective, constraints, _ = problems[best_name]
    rollout = js.simulate(robot, results[best_name].gait, controller, 20.0, ts=jnp.linspace(0.0, 20.0, FRAMES + 1))
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "best_gait.gif")
        frames = jsplot.animate(rollout, path, fps=8, max_frames=FRAMES + 1, dpi=50, view="follow", figsize=(5.6, 3.4))
        with open(path, "rb") as file:
            gif = file.read()
    print(f"{best_name}: {frames} frames, {len(gif) / 1e3:.0f} kB; "
          f"average speed over [10, 20] s {float(rollout.average_speed(10.0, 20.0)):.4f} m/s, "
          f"mean power {float(rollout.mean_power(10.0, 20.0)):.3f} W")
    Image(data=gif, format="gif")
    """),
]


# ---------------------------------------------------------------------------------------
# 04 Friction identification
# ---------------------------------------------------------------------------------------

FRICTION_ID = [
    md(r"""
    # Friction identification from a noisy trajectory

    The viscous friction coefficients $c_t$, $c_n$ of (2.22)–(2.25) are rarely known for a
    real surface. Here we generate an "observed" trajectory with known coefficients, add
    1 mm of Gaussian noise to the observed CM positions $\mathbf p(t_k)$, and identify
    the coefficients with `jaxsnake.fit_friction`: least squares on the positions,

    $$\min_{c_t, c_n}\ \frac1m\sum_k\big|\hat{\mathbf p}(t_k; c_t, c_n) -
    \mathbf p_k^{\mathrm{obs}}\big|^2,$$

    where $\hat{\mathbf p}$ comes from a rollout of the model (2.35) — the friction forces
    (2.16), (2.25) inside the link-angle dynamics (2.33)–(2.34) — under the gait and the
    linearising controller (2.44) that produced the observations. The gradient of the
    objective is taken through the whole Diffrax solve in reverse mode, and the fit is in
    $\log c$, so the coefficients stay positive. The Gauss–Newton standard errors come
    from one forward-mode Jacobian. We compare the recovered coefficients with the truth,
    look at the residuals and at the objective's landscape, and overlay the observed and
    the simulated paths.
    """),
    code(FIRST_CELL),
    code(r"""
    import os

    # Quick mode (JAXSNAKE_NOTEBOOK_QUICK=1): a shorter trajectory, fewer steps, a coarser landscape.
    QUICK = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK") == "1"
    T_OBS = 4.0 if QUICK else 10.0  # length of the observed trajectory (s)
    N_OBS = 41 if QUICK else 101  # observation times
    STEPS = 30 if QUICK else 150  # gradient steps of the fit
    N_LANDSCAPE = 5 if QUICK else 15  # grid points per coefficient for the landscape
    """),
    code(r"""
    %matplotlib inline
    import warnings

    import jax.numpy as jnp
    import matplotlib
    import numpy as np

    import jaxsnake as js
    import jaxsnake.plot as jsplot

    matplotlib.rcParams["figure.dpi"] = 80
    # tqdm's notebook progress bars need ipywidgets; nothing here shows a progress bar.
    warnings.filterwarnings("ignore", message="IProgress not found")
    """),
    md(r"""
    ## The observations

    The true surface: $c_t$ = 1.3 N s/m, $c_n$ = 7.5 N s/m. The robot (N = 10 links,
    $l$ = 0.07 m, $m$ = 1 kg) starts at rest and straight and performs lateral undulation
    ($\alpha$ = 0.5 rad, $\omega$ = 2 rad/s, $\delta$ = 0.5 rad) under the linearising PD
    controller. Its CM position is recorded at evenly spaced times with independent
    Gaussian noise of standard deviation σ = 1 mm on each coordinate.
    """),
    code(r"""
    TRUTH = {"ct": 1.3, "cn": 7.5}
    SIGMA = 1e-3  # m

    robot_true = js.SnakeRobot(10, 0.07, 1.0, js.ViscousFriction(**TRUTH))
    gait = js.LateralUndulation(amplitude=0.5, angular_frequency=2.0, phase_shift=0.5)
    controller = js.LinearisingPD(kp=20.0, kd=5.0)
    ts = jnp.linspace(0.0, T_OBS, N_OBS)

    truth = js.simulate(robot_true, gait, controller, T_OBS, ts=ts, rtol=1e-10, atol=1e-12)
    rng = np.random.default_rng(2013)
    observed = np.asarray(truth.position) + SIGMA * rng.normal(size=truth.position.shape)
    print(f"{N_OBS} observations over {T_OBS:g} s; the CM travels "
          f"{float(jnp.linalg.norm(truth.position[-1])):.3f} m")
    """),
    md(r"""
    ## The fit

    The first guess is isotropic, $c_t = c_n$ = 3 N s/m: a surface on which the robot
    could not move at all (Sect. 2.5.3). `fit_friction` steps with optax's L-BFGS by
    default, and stops once a step no longer changes the coefficients.
    """),
    code(r"""
    robot_guess = js.SnakeRobot(10, 0.07, 1.0, js.ViscousFriction(ct=3.0, cn=3.0))
    fit = js.fit_friction(robot_guess, gait, controller, ts, observed, observe="cm", steps=STEPS)

    print(f"{'':4s} {'truth':>8s} {'fitted':>9s} {'std. error':>11s} {'error / s.e.':>13s}")
    for name in ("ct", "cn"):
        value, error = fit.coefficients[name], fit.standard_errors[name]
        print(f"{name:4s} {TRUTH[name]:8.3f} {value:9.4f} {error:11.4f} {(value - TRUTH[name]) / error:+13.2f}")
    print(f"RMS position residual {1e3 * fit.rms:.3f} mm (noise sigma {1e3 * SIGMA:g} mm), "
          f"{len(fit.history.rms)} steps")
    ratio, true_ratio = fit.coefficients["cn"] / fit.coefficients["ct"], TRUTH["cn"] / TRUTH["ct"]
    print(f"cn / ct: truth {true_ratio:.4f}, fitted {ratio:.4f} (relative error {ratio / true_ratio - 1:+.1e}; "
          f"ct {fit.coefficients['ct'] / TRUTH['ct'] - 1:+.1e}, cn {fit.coefficients['cn'] / TRUTH['cn'] - 1:+.1e})")
    """),
    code(r"""
    fig = jsplot.new_figure(figsize=(12, 3.8))
    ax_rms, ax_coef, ax_bar = fig.subplots(1, 3)
    ax_rms.semilogy(1e3 * fit.history.rms)
    ax_rms.axhline(1e3 * SIGMA, color="0.4", ls=":", label="noise σ")
    ax_rms.set(xlabel="step", ylabel="RMS position residual (mm)", title="Convergence of the fit")
    ax_rms.legend()
    for k, (name, colour) in enumerate(zip(fit.history.names, ["tab:blue", "tab:orange"], strict=True)):
        ax_coef.plot(fit.history.coefficients[:, k], color=colour, label=f"${name[0]}_{name[1]}$")
        ax_coef.axhline(TRUTH[name], color=colour, ls=":", lw=1)
    ax_coef.set(xlabel="step", ylabel="coefficient (N s/m)", title="Coefficients (dotted: truth)")
    ax_coef.legend()
    names = list(fit.coefficients)
    ratio = [fit.coefficients[n] / TRUTH[n] for n in names]
    bars = [2 * fit.standard_errors[n] / TRUTH[n] for n in names]
    ax_bar.errorbar(range(len(names)), ratio, yerr=bars, fmt="o", capsize=6, label="fitted ± 2 s.e.")
    ax_bar.axhline(1.0, color="0.4", ls=":", label="truth")
    ax_bar.set_xticks(range(len(names)), [f"${n[0]}_{n[1]}$" for n in names])
    ax_bar.set(xlim=(-0.6, len(names) - 0.4), ylabel="fitted / true", title="Recovered coefficients")
    ax_bar.legend()
    fig
    """),
    md(r"""
    ## Residuals

    At the fit the residuals $\hat{\mathbf p}(t_k) - \mathbf p_k^{\mathrm{obs}}$ should
    look like the noise that was added: unstructured in time and distributed as
    $\mathcal N(0, \sigma^2)$.
    """),
    code(r"""
    residual = np.asarray(fit.trajectory.position) - observed
    fig = jsplot.new_figure(figsize=(12, 3.6))
    ax_t, ax_h = fig.subplots(1, 2, width_ratios=[2, 1])
    for k, (axis, colour) in enumerate(zip("xy", ["tab:blue", "tab:orange"], strict=True)):
        ax_t.plot(ts, 1e3 * residual[:, k], ".", color=colour, label=f"{axis}")
    ax_t.axhline(0.0, color="0.4", lw=0.8)
    ax_t.set(xlabel="t (s)", ylabel="residual (mm)", title="Position residuals at the fit")
    ax_t.legend()
    bins = np.linspace(-4, 4, 17)
    ax_h.hist(1e3 * residual.ravel(), bins=bins, density=True, alpha=0.6, label="residuals")
    grid = np.linspace(-4, 4, 200)
    ax_h.plot(grid, np.exp(-0.5 * grid**2) / np.sqrt(2 * np.pi), "k", label="N(0, 1 mm²)")
    ax_h.set(xlabel="residual (mm)", ylabel="density (1/mm)", title="Residual distribution")
    ax_h.legend(fontsize=8)
    print(f"residual mean {1e3 * residual.mean():+.3f} mm, standard deviation {1e3 * residual.std():.3f} mm")
    fig
    """),
    md(r"""
    ## The objective's landscape

    The RMS residual over a grid of $(c_t, c_n)$, from one batched `jaxsnake.sweep`, with
    the path of the fit. The valley runs along a line of nearly constant $c_n/c_t$: the
    ratio sets the speed and is well determined, while the overall level of friction is
    seen only through the transients. The errors of the two fitted coefficients are
    therefore strongly correlated, along the valley, and their ratio is recovered more
    precisely than either of them.
    """),
    code(r"""
    ct_grid = np.geomspace(0.4, 4.0, N_LANDSCAPE)
    cn_grid = np.geomspace(2.0, 20.0, N_LANDSCAPE)
    CT, CN = np.meshgrid(ct_grid, cn_grid, indexing="xy")
    batch_robot = js.SnakeRobot(10, 0.07, 1.0, js.ViscousFriction(ct=CT.ravel(), cn=CN.ravel()))
    rollouts = js.sweep(batch_robot, gait, controller, T_OBS, ts=ts, rtol=1e-8, atol=1e-10)
    rms = np.sqrt(np.mean((np.asarray(rollouts.position) - observed) ** 2, axis=(1, 2))).reshape(CT.shape)

    fig = jsplot.new_figure(figsize=(6.8, 5))
    ax = fig.add_subplot()
    levels = np.geomspace(1.0, 1e3 * rms.max(), 16)  # mm; the noise floor is 1 mm
    contours = ax.contourf(CT, CN, np.maximum(1e3 * rms, 1.0), levels=levels, norm=matplotlib.colors.LogNorm(), cmap="viridis")
    ticks = [t for t in (1, 3, 10, 30, 100, 300, 1000) if t <= levels[-1]]
    fig.colorbar(contours, ax=ax, ticks=ticks, format="%g", label="RMS position residual (mm)")
    path = fit.history.coefficients
    ax.plot(path[:, 0], path[:, 1], "w.-", ms=4, lw=1, label="fit path")
    ax.plot(*path[0], "ws", label="first guess")
    ax.plot(fit.coefficients["ct"], fit.coefficients["cn"], "o", mfc="none", mec="orange", ms=13, mew=2, label="fitted")
    ax.plot(TRUTH["ct"], TRUTH["cn"], "r*", ms=10, label="truth")
    ax.set(xscale="log", yscale="log", xlabel="$c_t$ (N s/m)", ylabel="$c_n$ (N s/m)",
           title="Least-squares objective over the friction coefficients")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        axis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    ax.tick_params(which="minor", labelsize=7)
    ax.legend(fontsize=8, loc="upper left", facecolor="0.8")
    fig
    """),
    md(r"""
    ## Observed against simulated paths
    """),
    code(r"""
    guess = js.simulate(robot_guess, gait, controller, T_OBS, ts=ts, rtol=1e-10, atol=1e-12)
    fig = jsplot.new_figure(figsize=(11, 4.2))
    ax = fig.add_subplot()
    fitted_xy = np.asarray(fit.trajectory.position)
    for k in np.linspace(0, N_OBS - 1, 5).astype(int):
        jsplot.draw_snake(ax, fit.robot, fit.trajectory.x[k], color="tab:orange", alpha=0.3, show_heading=False)
    ax.plot(fitted_xy[:, 0], fitted_xy[:, 1], "tab:orange", lw=1.5, zorder=5,
            label=f"fitted: $c_t$ = {fit.coefficients['ct']:.3f}, $c_n$ = {fit.coefficients['cn']:.3f} N s/m")
    ax.plot(observed[:, 0], observed[:, 1], "k.", ms=3, zorder=6, label="observed CM (1 mm noise)")
    ax.plot(guess.position[:, 0], guess.position[:, 1], "x", color="tab:gray", ms=8, zorder=6,
            label="first guess $c_t = c_n$ = 3 N s/m: the CM stays at the origin")
    ax.set_aspect("equal")
    ax.set(xlabel="x (m)", ylabel="y (m)", title="CM path: observations and the fitted model (robot at five instants)")
    ax.legend(fontsize=8, loc="upper left")
    fig
    """),
]


NOTEBOOKS = {
    "01_model_tour": MODEL_TOUR,
    "02_gait_maps": GAIT_MAPS,
    "03_gait_optimisation": GAIT_OPTIMISATION,
    "04_friction_identification": FRICTION_ID,
}


# ---------------------------------------------------------------------------------------
# Writing and executing
# ---------------------------------------------------------------------------------------


def make_notebook(cells) -> nbformat.NotebookNode:
    notebook = nbformat.v4.new_notebook()
    notebook.cells = [nbformat.from_dict(dict(cell)) for cell in cells]
    for k, cell in enumerate(notebook.cells):
        cell["id"] = f"cell-{k:02d}"  # stable ids keep rebuilt notebooks' diffs small
    notebook.metadata = {
        "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
        "language_info": {"name": "python"},
    }
    nbformat.validator.normalize(notebook)
    return notebook


def write_atomically(notebook, path: pathlib.Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            nbformat.write(notebook, handle)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's file is private; a notebook is not
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def format_with_ruff(path: pathlib.Path) -> None:
    ruff = shutil.which("ruff")
    command = [ruff] if ruff else [sys.executable, "-m", "ruff"]
    try:
        subprocess.run([*command, "format", "--quiet", str(path)], check=True)
    except (OSError, subprocess.CalledProcessError) as error:
        print(f"  (not formatted: {error})")


def execute(path: pathlib.Path, *, quick: bool, timeout: int = 600) -> float:
    from nbclient import NotebookClient

    notebook = nbformat.read(path, as_version=4)
    env_before = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK")
    os.environ["JAXSNAKE_NOTEBOOK_QUICK"] = "1" if quick else "0"
    try:
        start = time.perf_counter()
        client = NotebookClient(
            notebook,
            timeout=timeout,
            kernel_name="python3",
            record_timing=False,
            resources={"metadata": {"path": str(HERE)}},
        )
        client.execute()
        elapsed = time.perf_counter() - start
    finally:
        if env_before is None:
            os.environ.pop("JAXSNAKE_NOTEBOOK_QUICK", None)
        else:
            os.environ["JAXSNAKE_NOTEBOOK_QUICK"] = env_before
    check_outputs(notebook, path.name)
    write_atomically(notebook, path)
    return elapsed


def output_text(output) -> str:
    """The text of a cell output: streams, plain-text and HTML data, tracebacks; not images."""
    parts = [output.get("text", ""), output.get("evalue", ""), *output.get("traceback", [])]
    for mime, data in output.get("data", {}).items():
        if not mime.startswith("image/"):
            parts.append(data if isinstance(data, str) else json.dumps(data))
    return "\n".join(p if isinstance(p, str) else "".join(p) for p in parts)


def check_outputs(notebook, name: str) -> None:
    """Refuse to save outputs that carry this machine's paths."""
    places = {str(HERE.parent), os.path.expanduser("~"), tempfile.gettempdir()}
    pattern = re.compile("|".join(re.escape(p) for p in places if len(p) > 1))
    for k, cell in enumerate(notebook.cells):
        for output in cell.get("outputs", []):
            found = pattern.search(output_text(output))
            if found:
                raise RuntimeError(f"{name}, cell {k}: output mentions {found.group(0)!r}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebooks to build (default: all)")
    parser.add_argument("--no-execute", action="store_true", help="write without outputs")
    parser.add_argument("--quick", action="store_true", help="execute in quick mode")
    args = parser.parse_args(argv)
    names = args.names or list(NOTEBOOKS)
    for name in names:
        name = name.removesuffix(".ipynb")
        if name not in NOTEBOOKS:
            parser.error(f"unknown notebook {name!r}; choose from {', '.join(NOTEBOOKS)}")
        path = HERE / f"{name}.ipynb"
        write_atomically(make_notebook(NOTEBOOKS[name]), path)
        format_with_ruff(path)
        if args.no_execute:
            print(f"{path.name}: written")
            continue
        elapsed = execute(path, quick=args.quick)
        size = path.stat().st_size / 1e6
        print(f"{path.name}: executed in {elapsed:.1f} s, {size:.2f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
