# %% [markdown]
# # A tour of the model
#
# This notebook evaluates, one by one, every quantity of the *complex model* of a planar
# N-link snake robot in chapter 2 of Liljebäck, Pettersen, Stavdahl and Gravdahl,
# *Snake Robots* (Springer 2013), on one robot in one state:
#
# | quantity | jaxsnake | book |
# | --- | --- | --- |
# | joint angles $\phi = \mathbf D\theta$ | `to_joint_coordinates` | (2.1) |
# | heading $\bar\theta$ | `heading` | (2.2) |
# | forward velocity $\bar v_t$ | `forward_velocity` | (2.5) |
# | link CM positions | `link_positions` | (2.11) |
# | link CM velocities | `link_velocities`, `kinematics.link_velocities_sigma` | (2.12), (2.13)–(2.14) |
# | ground friction forces | `friction_forces` with each friction law | (2.16)–(2.25) |
# | $\mathbf M_\theta$, $\mathbf W$ | `dynamics.mass_matrix`, `dynamics.coriolis_matrix` | (2.34a)–(2.34b) |
# | the model $\dot{\mathbf x} = \mathbf F(\mathbf x, \mathbf u)$ | `dynamics` | (2.33)–(2.35) |
# | joint constraint forces | `constraint_forces` | (2.32) |
# | joint coordinates and the model in them | `to_joint_coordinates`, `joint_space_model` | (2.36)–(2.41) |
# | partial feedback linearisation | `linearising_torque` | (2.44)–(2.45) |
# | the control-affine form | `control_affine` | (2.46)–(2.48) |
#
# It then draws the robot with its friction forces, shows with two short rollouts that
# isotropic viscous friction cannot move the centre of mass (CM) while anisotropic
# friction propels it (Sect. 2.5), and checks along a rollout that the linearising
# controller (2.44) makes the joint accelerations equal the new input,
# $\ddot\phi = \bar{\mathbf u}$ (2.45a).

# %%
import jax

jax.config.update("jax_enable_x64", True)

# %%
import os

# Quick mode (JAXSNAKE_NOTEBOOK_QUICK=1) shortens the rollouts.
QUICK = os.environ.get("JAXSNAKE_NOTEBOOK_QUICK") == "1"
T_ROLLOUT = 6.0 if QUICK else 20.0  # rollout horizon (s)
N_SAVE = 121 if QUICK else 401  # save times per rollout

# %%
# %matplotlib inline
import jax.numpy as jnp
import matplotlib
import numpy as np

import jaxsnake as js
import jaxsnake.plot as jsplot
from jaxsnake.dynamics import coriolis_matrix, mass_matrix
from jaxsnake.kinematics import difference_matrix, link_velocities_sigma, split_state

matplotlib.rcParams["figure.dpi"] = 80
np.set_printoptions(precision=4, suppress=True, linewidth=100)

# %% [markdown]
# ## The robot and a state
#
# A robot like the book's: N = 10 links of half-length $l$ = 0.07 m and mass
# $m$ = 1 kg, with $J = ml^2/3$ (Sect. 2.3) and anisotropic viscous friction
# $c_t$ = 1, $c_n$ = 10 N s/m (2.22). The state is
# $\mathbf x = [\theta, \mathbf p, \dot\theta, \dot{\mathbf p}] \in \mathbb R^{2N+4}$
# (2.35). We pick a bent, moving state from joint coordinates (2.36)–(2.37): joint angles
# on a travelling wave $\phi_i = 0.5\sin(-(i-1)\,0.6)$ rad, their rates, a head angle
# $\theta_N = 0.1$ rad and a CM velocity $\dot{\mathbf p} = (0.1, 0.02)$ m/s.

# %%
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
print(
    "joint angles D theta = phi (2.1), error:", np.max(np.abs(difference_matrix(N) @ theta - phi))
)

# %% [markdown]
# ## Kinematics: positions, velocities, heading, forward velocity
#
# Link CM positions (2.11), $\mathbf X = -l\mathbf K^T\cos\theta + \mathbf e p_x$,
# and velocities (2.12), $\dot{\mathbf X} = l\mathbf K^T\mathbf S_\theta\dot\theta +
# \mathbf e\dot p_x$. The same velocities row by row with the vectors $\sigma_i$ of
# (2.13)–(2.14) must agree. The mean of the link positions is the CM $\mathbf p$.

# %%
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
print(
    f"d/dt (2.11) against (2.12): max difference {np.max(np.abs(dXY - jnp.stack([X_dot, Y_dot]))):.1e} m/s"
)

theta_bar = js.heading(robot, x)
v_t = js.forward_velocity(robot, x)
print(f"heading (2.2): {float(theta_bar):.4f} rad = mean(theta) = {float(np.mean(theta)):.4f}")
print(f"forward velocity (2.5): {float(v_t):.4f} m/s")

# %% [markdown]
# ## Friction forces of each law
#
# `friction_forces` evaluates (2.16) with the robot's own law: viscous friction
# (2.22)–(2.25) — isotropic (2.20)–(2.21) when $c_t = c_n$ —, Coulomb friction
# (2.17)–(2.19), exactly or with $\mathrm{sgn}(v)$ smoothed to $\tanh(v/\varepsilon)$,
# and, beyond the book, Coulomb friction that differs forward and backward along the
# link (`DirectionalCoulombFriction`, belly scales). The net force
# $\sum_i \mathbf f_{R,i} = Nm\ddot{\mathbf p}$ (2.33b) is what moves the CM.

# %%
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
print(
    "isotropic: net force + c N p_dot =",
    np.asarray([f_x.sum(), f_y.sum()]) + 5.5 * N * np.asarray(p_dot),
)

# %%
fig = jsplot.new_figure(figsize=(11, 6.2))
axes = fig.subplots(2, 3).ravel()
for ax, (name, r) in zip(axes, robots.items(), strict=False):
    # link CM velocities (2.12) in grey, 0.1 s of motion long
    ax.quiver(
        X,
        Y,
        0.1 * X_dot,
        0.1 * Y_dot,
        angles="xy",
        scale_units="xy",
        scale=1.0,
        color="0.55",
        width=0.004,
    )
    jsplot.draw_snake(ax, r, x, friction_arrows=True)
    f_x, f_y = js.friction_forces(r, x)
    ax.set_aspect("equal")
    ax.set_title(
        f"{name}\nnet force ({float(f_x.sum()):.2f}, {float(f_y.sum()):.2f}) N", fontsize=9
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
axes[-1].axis("off")
axes[-1].text(
    0.0,
    0.5,
    "Red arrows: friction force on each link (2.16),\n"
    "scaled per panel so the largest is 0.8 link lengths.\n"
    "Grey arrows: link CM velocities (2.12), times 0.1 s.\n"
    "Filled dot: head (link N); cross and black arrow:\nCM and heading (2.2).",
    va="center",
)
fig.suptitle("The robot in the chosen state, with the ground friction forces of five laws")
fig

# %% [markdown]
# ## The dynamics in link angles
#
# $\mathbf M_\theta = J\mathbf I + ml^2\mathbf S_\theta\mathbf V\mathbf S_\theta +
# ml^2\mathbf C_\theta\mathbf V\mathbf C_\theta$ (2.34a) is symmetric positive definite;
# $\mathbf W$ (2.34b) is antisymmetric. The model (2.33)–(2.35),
# $\mathbf M_\theta\ddot\theta + \mathbf W\dot\theta^2 - l\mathbf S_\theta\mathbf K
# \mathbf f_{R,x} + l\mathbf C_\theta\mathbf K\mathbf f_{R,y} = \mathbf D^T\mathbf u$,
# $Nm\ddot{\mathbf p} = \mathbf E^T\mathbf f_R$, is evaluated below with joint torques
# $u_i = 0.05\cos i$ N m, and the joint constraint forces (2.32) with it.

# %%
M = mass_matrix(robot, theta)
W = coriolis_matrix(robot, theta)
eig = np.linalg.eigvalsh(np.asarray(M))
print(
    f"M_theta: symmetric to {np.max(np.abs(M - M.T)):.1e}, eigenvalues in [{eig.min():.3e}, {eig.max():.3e}] kg m^2"
)
print(f"W: antisymmetric to {np.max(np.abs(W + W.T)):.1e}")

fig = jsplot.new_figure(figsize=(10, 4))
for ax, (name, A, cmap) in zip(
    fig.subplots(1, 2),
    [(r"$M_\theta$ (2.34a)", M, "viridis"), ("$W$ (2.34b)", W, "RdBu_r")],
    strict=True,
):
    lim = float(np.max(np.abs(A)))
    image = ax.imshow(np.asarray(A), cmap=cmap, vmin=-lim if cmap == "RdBu_r" else None, vmax=lim)
    fig.colorbar(image, ax=ax, label="kg m$^2$")
    ax.set_title(name)
    ax.set_xlabel("column (link)")
    ax.set_ylabel("row (link)")
fig

# %%
u = 0.05 * jnp.cos(jnp.arange(N - 1.0))
x_dot = js.dynamics(robot, x, u)
theta_ddot, p_ddot = x_dot[N + 2 : 2 * N + 2], x_dot[2 * N + 2 :]
print("theta_ddot (rad/s^2):", np.asarray(theta_ddot))
print("p_ddot (m/s^2):      ", np.asarray(p_ddot))
f_x, f_y = js.friction_forces(robot, x)
print(
    "N m p_ddot - sum f_R (2.29):",
    np.asarray(N * robot.mass * p_ddot - jnp.stack([f_x.sum(), f_y.sum()])),
)
h_x, h_y = js.constraint_forces(robot, x, u)
print("h_x (N):", np.asarray(h_x))
print("h_y (N):", np.asarray(h_y))


# %% [markdown]
# The constraint forces of (2.32) close each link's force balance (2.26)–(2.27),
# $m\ddot x_i = f_{R,x,i} + h_{x,i} - h_{x,i-1}$ (with $h_0 = h_N = 0$), where the link
# accelerations $\ddot x_i$ are the time derivative of (2.12) along the model (a
# Jacobian–vector product), and its torque balance (2.30),
# $J\ddot\theta_i = u_i - u_{i-1} - l\sin\theta_i(h_{x,i} + h_{x,i-1})
# + l\cos\theta_i(h_{y,i} + h_{y,i-1})$.


# %%
def link_velocity_stack(state):
    return jnp.stack(js.link_velocities(robot, state))


_, link_acc = jax.jvp(link_velocity_stack, (x,), (x_dot,))
difference = lambda h: jnp.concatenate([h, jnp.zeros(1)]) - jnp.concatenate([jnp.zeros(1), h])
total = lambda h: jnp.concatenate([h, jnp.zeros(1)]) + jnp.concatenate([jnp.zeros(1), h])
m, l, J = robot.mass, robot.half_length, robot.inertia
balance_x = m * link_acc[0] - f_x - difference(h_x)
balance_y = m * link_acc[1] - f_y - difference(h_y)
torque = (
    J * theta_ddot
    - difference(u)
    + l * jnp.sin(theta) * total(h_x)
    - l * jnp.cos(theta) * total(h_y)
)
print(
    f"force balance (2.26) of every link: max residual {max(np.max(np.abs(balance_x)), np.max(np.abs(balance_y))):.1e} N"
)
print(f"torque balance (2.30) of every link: max residual {np.max(np.abs(torque)):.1e} N m")

# %% [markdown]
# ## Joint coordinates and the model in them
#
# With $\mathbf q_\phi = [\bar\phi, \mathbf p]$, $\bar\phi = [\phi_1, \dots,
# \phi_{N-1}, \theta_N]$ and $\theta = \mathbf H\bar\phi$ (2.36)–(2.37), the model reads
# $\bar{\mathbf M}\ddot{\mathbf q}_\phi + \bar{\mathbf W} + \bar{\mathbf G}\mathbf f_R =
# \bar{\mathbf B}\mathbf u$ (2.39)–(2.40). The accelerations of `dynamics` must satisfy
# it. Partitioned into actuated $\mathbf q_a = \phi$ and unactuated
# $\mathbf q_u = [\theta_N, \mathbf p]$ coordinates (2.41), the linearising controller
# (2.44) chooses $\mathbf u$ so that $\ddot{\mathbf q}_a = \bar{\mathbf u}$ (2.45a), and
# the closed loop is the control-affine system
# $\dot{\mathbf z} = \mathbf f(\mathbf z) + \mathbf g(\mathbf z)\bar{\mathbf u}$
# (2.46)–(2.48).

# %%
z = js.to_joint_coordinates(robot, x)
print(
    f"round trip x -> z -> x: max error {np.max(np.abs(js.from_joint_coordinates(robot, z) - x)):.1e}"
)
M_bar, W_bar, G_bar, B_bar = js.joint_space_model(robot, z)
print(
    "shapes: M_bar",
    M_bar.shape,
    " W_bar",
    W_bar.shape,
    " G_bar",
    G_bar.shape,
    " B_bar",
    B_bar.shape,
)

# z is linear in x, so the joint-space accelerations are z of x_dot's second half.
z_dot = js.to_joint_coordinates(robot, x_dot)
q_ddot = z_dot[N + 2 :]
f_R = jnp.concatenate([f_x, f_y])
residual = M_bar @ q_ddot + W_bar + G_bar @ f_R - B_bar @ u
print(f"(2.39) with the accelerations of (2.35): max residual {np.max(np.abs(residual)):.1e}")

# %%
u_bar = jnp.linspace(-1.0, 1.0, N - 1)  # the new input: wanted joint accelerations (rad/s^2)
u_lin = js.linearising_torque(robot, z, u_bar)  # (2.44)
phi_ddot = difference_matrix(N) @ js.dynamics(robot, x, u_lin)[N + 2 : 2 * N + 2]
print("torques of (2.44) (N m):", np.asarray(u_lin))
print(f"phi_ddot - u_bar under (2.44): max {np.max(np.abs(phi_ddot - u_bar)):.1e} rad/s^2")

f, g = js.control_affine(robot, z)  # (2.47)-(2.48)
z_dot_lin = js.to_joint_coordinates(robot, js.dynamics(robot, x, u_lin))
print(
    f"f + g u_bar against the model under (2.44): max difference {np.max(np.abs(f + g @ u_bar - z_dot_lin)):.1e}"
)

x_dot_fast, u_fast = js.linearised_dynamics(robot, x, u_bar)  # the same without a solve
print(
    f"linearised_dynamics against dynamics(x, (2.44)): {np.max(np.abs(x_dot_fast - js.dynamics(robot, x, u_lin))):.1e}"
)

# %% [markdown]
# ## Isotropic friction cannot propel the robot
#
# Under isotropic viscous friction (2.20)–(2.21) the net friction force is
# $\sum_i \mathbf f_{R,i} = -c\sum_i \dot{\mathbf p}_i = -cN\dot{\mathbf p}$, so (2.33b)
# gives $\ddot{\mathbf p} = -(c/m)\dot{\mathbf p}$: started at rest, the CM never moves,
# whatever the joints do. With $c_n > c_t$ the same gait — lateral undulation
# $\phi_{i,\mathrm{ref}} = \alpha\sin(\omega t + (i-1)\delta)$, $\alpha$ = 0.5 rad,
# $\omega$ = 2 rad/s, $\delta$ = 0.5 rad, tracked by the linearising PD controller —
# propels the robot. The isotropic coefficient $c = (c_t + c_n)/2$ = 5.5 N s/m.

# %%
gait = js.LateralUndulation(amplitude=0.5, angular_frequency=2.0, phase_shift=0.5)
controller = js.LinearisingPD(kp=20.0, kd=5.0)
ts = jnp.linspace(0.0, T_ROLLOUT, N_SAVE)
robot_iso = robots["isotropic viscous, c=5.5 N s/m"]
rollout_iso = js.simulate(robot_iso, gait, controller, T_ROLLOUT, ts=ts)
rollout = js.simulate(robot, gait, controller, T_ROLLOUT, ts=ts)
print(
    f"isotropic:   max |p| over the rollout = {float(jnp.max(jnp.abs(rollout_iso.position))):.1e} m"
)
print(
    f"anisotropic: CM travelled {float(jnp.linalg.norm(rollout.position[-1])):.3f} m, "
    f"average forward velocity over the last two periods {float(rollout.average_forward_velocity(periods=2)):.4f} m/s"
)

# %%
fig = jsplot.new_figure(figsize=(11, 3.8))
ax_path, ax_x = fig.subplots(1, 2, width_ratios=[1.6, 1])
for tr, name, colour in [
    (rollout, "anisotropic, $c_n/c_t$ = 10", "tab:blue"),
    (rollout_iso, "isotropic, $c_t = c_n$", "tab:red"),
]:
    X_links, Y_links = tr.link_positions()
    ax_path.plot(tr.position[:, 0], tr.position[:, 1], color=colour, label=f"CM, {name}")
    ax_path.plot(
        X_links[:, -1], Y_links[:, -1], color=colour, lw=0.6, alpha=0.5, label=f"head, {name}"
    )
    ax_x.plot(tr.ts, tr.position[:, 0], color=colour, label=name)
for k in np.linspace(0, N_SAVE - 1, 4).astype(int):
    jsplot.draw_snake(ax_path, robot, rollout.x[k], alpha=0.6, show_heading=False)
jsplot.draw_snake(
    ax_path, robot_iso, rollout_iso.x[-1], color="tab:red", alpha=0.6, show_heading=False
)
ax_path.set_aspect("equal")
ax_path.set(xlabel="x (m)", ylabel="y (m)", title="CM and head paths, robot at four instants")
ax_path.legend(fontsize=7, loc="upper left")
ax_x.set(xlabel="t (s)", ylabel="$p_x$ (m)", title="CM position along x")
ax_x.legend(fontsize=8)
fig

# %% [markdown]
# ## The linearising controller makes $\ddot\phi = \bar{\mathbf u}$
#
# `LinearisingPD` sets $\bar{\mathbf u} = \ddot\phi_{ref} + k_d(\dot\phi_{ref} -
# \dot\phi) + k_p(\phi_{ref} - \phi)$ and applies the torques (2.44). At every saved
# state of the rollout we recompute $\bar{\mathbf u}$ and the torques of (2.44), feed the
# rollout's torques to the model (2.35) and compare the resulting joint accelerations
# $\ddot\phi = \mathbf D\ddot\theta$ with $\bar{\mathbf u}$. The tracking error then obeys
# $\ddot e + k_d\dot e + k_p e = 0$ and decays from the straight initial shape.

# %%
D = difference_matrix(N)


@jax.jit
def check(t, state, u_saved):
    reference = gait.reference(t, robot, state)
    u_bar = controller.joint_acceleration(robot, state, reference)
    torques = js.linearising_torque(robot, js.to_joint_coordinates(robot, state), u_bar)
    phi_ddot = D @ js.dynamics(robot, state, u_saved)[N + 2 : 2 * N + 2]
    return (
        jnp.max(jnp.abs(phi_ddot - u_bar)),
        jnp.max(jnp.abs(torques - u_saved)),
        jnp.max(jnp.abs(u_bar)),
    )


acc_err, torque_err, u_bar_max = jax.vmap(check)(rollout.ts, rollout.x, rollout.u)
print(
    f"max |phi_ddot - u_bar| over {N_SAVE} states: {float(acc_err.max()):.2e} rad/s^2 "
    f"(|u_bar| up to {float(u_bar_max.max()):.2f} rad/s^2)"
)
print(f"max |u_rollout - u(2.44)|: {float(torque_err.max()):.2e} N m")

# %%
jsplot.plot_joint_tracking(rollout, gait)

# %%
jsplot.plot_torques_and_power(rollout)
