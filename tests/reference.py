"""Independent first-principles NumPy reference for the planar N-link snake robot.

This module shares no code with `jaxsnake`. It is written in plain NumPy (float64) from
the physics of Liljebäck et al., *Snake Robots* (2013), chapter 2, but deliberately *not*
from the book's closed-form matrices: it never forms $M_\\theta$, $W$, $K$ or $V$.

- Link positions and velocities are obtained by walking the chain from link 1 with the
  joint constraints (2.6) and shifting so that the mean equals the CM position (2.4).
- Friction is applied link by link: rotate the CM velocity into the link frame with the
  rotation matrix (2.3), apply the friction law there, rotate back.
- The dynamics are solved as one dense linear system in the link CM accelerations, the
  link angular accelerations and the joint constraint forces, from the force balance
  (2.26), the torque balance (2.30) and the twice-differentiated joint constraints (2.6).
- The joint-space quantities (2.39)-(2.48) are obtained from the kinetic energy: the mass
  matrix is $J_q^T \\mathrm{diag}(m, \\dots, J, \\dots) J_q$ with $J_q$ the Jacobian from
  $\\dot q_\\phi$ to link velocities, the friction map is the transposed position Jacobian,
  and the velocity-product term is whatever balances the first-principles dynamics.

State layout (2.35): ``x = [theta (N), p (2), theta_dot (N), p_dot (2)]``.
Joint layout (2.47): ``z = [phi (N-1), theta_N, p_x, p_y, phi_dot, theta_N_dot, p_dot]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

G_DEFAULT = 9.81


# ----------------------------------------------------------------------------------------
# Parameters
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RefFriction:
    """A friction law, described by its kind and coefficients.

    kind: "viscous" (ct, cn), "coulomb" (mu_t, mu_n, g, smoothing) or
    "directional" (mu_forward, mu_backward, mu_normal, g, smoothing).
    """

    kind: str
    params: dict = field(default_factory=dict)

    def get(self, name, default=None):
        return self.params.get(name, default)


@dataclass(frozen=True)
class RefRobot:
    n_links: int
    half_length: float
    mass: float
    friction: RefFriction
    inertia: float | None = None

    @property
    def J(self) -> float:
        if self.inertia is None:
            return self.mass * self.half_length**2 / 3.0
        return float(self.inertia)


def split_state(x, n):
    x = np.asarray(x, dtype=np.float64)
    assert x.shape == (2 * n + 4,), x.shape
    theta = x[:n]
    p = x[n : n + 2]
    theta_dot = x[n + 2 : 2 * n + 2]
    p_dot = x[2 * n + 2 :]
    return theta, p, theta_dot, p_dot


# ----------------------------------------------------------------------------------------
# Kinematics by walking the chain
# ----------------------------------------------------------------------------------------


def link_positions_chain(theta, p, l):
    """CM positions of the links: walk (2.6) from link 1, then shift the mean onto p (2.4)."""
    theta = np.asarray(theta, dtype=np.float64)
    n = theta.size
    X = np.zeros(n)
    Y = np.zeros(n)
    for i in range(n - 1):
        X[i + 1] = X[i] + l * np.cos(theta[i]) + l * np.cos(theta[i + 1])
        Y[i + 1] = Y[i] + l * np.sin(theta[i]) + l * np.sin(theta[i + 1])
    X += p[0] - X.mean()
    Y += p[1] - Y.mean()
    return X, Y


def link_velocities_chain(theta, theta_dot, p_dot, l):
    """CM velocities: time derivative of the chain walk, mean shifted onto p_dot."""
    theta = np.asarray(theta, dtype=np.float64)
    n = theta.size
    Xd = np.zeros(n)
    Yd = np.zeros(n)
    for i in range(n - 1):
        j = i + 1
        Xd[j] = Xd[i] - l * np.sin(theta[i]) * theta_dot[i] - l * np.sin(theta[j]) * theta_dot[j]
        Yd[j] = Yd[i] + l * np.cos(theta[i]) * theta_dot[i] + l * np.cos(theta[j]) * theta_dot[j]
    Xd += p_dot[0] - Xd.mean()
    Yd += p_dot[1] - Yd.mean()
    return Xd, Yd


def link_accelerations_chain(theta, theta_dot, theta_ddot, p_ddot, l):
    """CM accelerations: second time derivative of the chain walk, mean shifted onto p_ddot."""
    theta = np.asarray(theta, dtype=np.float64)
    n = theta.size
    Xdd = np.zeros(n)
    Ydd = np.zeros(n)
    c, s = np.cos(theta), np.sin(theta)
    for i in range(n - 1):
        j = i + 1
        Xdd[j] = (
            Xdd[i]
            - l * (c[i] * theta_dot[i] ** 2 + s[i] * theta_ddot[i])
            - l * (c[j] * theta_dot[j] ** 2 + s[j] * theta_ddot[j])
        )
        Ydd[j] = (
            Ydd[i]
            + l * (c[i] * theta_ddot[i] - s[i] * theta_dot[i] ** 2)
            + l * (c[j] * theta_ddot[j] - s[j] * theta_dot[j] ** 2)
        )
    Xdd += p_ddot[0] - Xdd.mean()
    Ydd += p_ddot[1] - Ydd.mean()
    return Xdd, Ydd


def link_positions(robot: RefRobot, x):
    theta, p, _, _ = split_state(x, robot.n_links)
    return link_positions_chain(theta, p, robot.half_length)


def link_velocities(robot: RefRobot, x):
    theta, _, theta_dot, p_dot = split_state(x, robot.n_links)
    return link_velocities_chain(theta, theta_dot, p_dot, robot.half_length)


def heading(robot: RefRobot, x):
    theta, _, _, _ = split_state(x, robot.n_links)
    return float(np.sum(theta) / robot.n_links)


def forward_velocity(robot: RefRobot, x):
    _, _, _, p_dot = split_state(x, robot.n_links)
    th = heading(robot, x)
    return float(p_dot[0] * np.cos(th) + p_dot[1] * np.sin(th))


# ----------------------------------------------------------------------------------------
# Friction, link by link
# ----------------------------------------------------------------------------------------


def rotation(theta_i):
    """R_link,i^global of (2.3): maps link-frame vectors to the global frame."""
    c, s = np.cos(theta_i), np.sin(theta_i)
    return np.array([[c, -s], [s, c]])


def _smooth_sign(v, smoothing):
    if smoothing is None:
        return np.sign(v)
    return np.tanh(v / smoothing)


def friction_law_link_frame(v_link, mass, friction: RefFriction):
    """Friction force in the link frame given the link-frame CM velocity (vt, vn)."""
    vt, vn = float(v_link[0]), float(v_link[1])
    kind = friction.kind
    if kind == "viscous":
        return np.array([-friction.get("ct") * vt, -friction.get("cn") * vn])
    g = friction.get("g", G_DEFAULT)
    eps = friction.get("smoothing", None)
    if kind == "coulomb":
        st, sn = _smooth_sign(vt, eps), _smooth_sign(vn, eps)
        return -mass * g * np.array([friction.get("mu_t") * st, friction.get("mu_n") * sn])
    if kind == "directional":
        mu_f = friction.get("mu_forward")
        mu_b = friction.get("mu_backward")
        mu_n = friction.get("mu_normal")
        if eps is None:
            # Moving forward (towards the head, +x of the link): resisted by mu_forward;
            # moving backward: resisted by mu_backward; at rest: no force.
            if vt > 0:
                ft = -mass * g * mu_f
            elif vt < 0:
                ft = mass * g * mu_b
            else:
                ft = 0.0
        else:
            s = np.tanh(vt / eps)
            # s (mu_avg + mu_diff s) written as a blend of the two one-sided laws.
            ft = -mass * g * (mu_f * (s + s * s) / 2.0 + mu_b * (s - s * s) / 2.0)
        fn = -mass * g * mu_n * _smooth_sign(vn, eps)
        return np.array([ft, fn])
    raise ValueError(f"unknown friction kind {kind!r}")


def friction_forces_from_velocities(theta, Xd, Yd, mass, friction: RefFriction):
    """Global-frame friction force on every link, (f_x, f_y), each (N,)."""
    n = len(theta)
    fx = np.zeros(n)
    fy = np.zeros(n)
    for i in range(n):
        R = rotation(theta[i])
        v_link = R.T @ np.array([Xd[i], Yd[i]])
        f_global = R @ friction_law_link_frame(v_link, mass, friction)
        fx[i], fy[i] = f_global
    return fx, fy


def friction_forces(robot: RefRobot, x):
    theta, _, theta_dot, p_dot = split_state(x, robot.n_links)
    Xd, Yd = link_velocities_chain(theta, theta_dot, p_dot, robot.half_length)
    return friction_forces_from_velocities(theta, Xd, Yd, robot.mass, robot.friction)


def link_frame_velocities(robot: RefRobot, x):
    """(v_t, v_n) of every link, each (N,)."""
    theta, _, theta_dot, p_dot = split_state(x, robot.n_links)
    Xd, Yd = link_velocities_chain(theta, theta_dot, p_dot, robot.half_length)
    c, s = np.cos(theta), np.sin(theta)
    return c * Xd + s * Yd, -s * Xd + c * Yd


# ----------------------------------------------------------------------------------------
# Dynamics: one dense linear system
# ----------------------------------------------------------------------------------------


def solve_dynamics(robot: RefRobot, x, u):
    """Solve the Newton-Euler equations of all links at once.

    Unknowns: [xdd (N), ydd (N), thdd (N), hx (N-1), hy (N-1)].
    Returns a dict with x_dot, h_x, h_y, link accelerations and friction forces.
    """
    n = robot.n_links
    l, m, J = robot.half_length, robot.mass, robot.J
    theta, p, theta_dot, p_dot = split_state(x, n)
    u = np.asarray(u, dtype=np.float64)
    assert u.shape == (n - 1,), u.shape
    Xd, Yd = link_velocities_chain(theta, theta_dot, p_dot, l)
    fx, fy = friction_forces_from_velocities(theta, Xd, Yd, m, robot.friction)
    c, s = np.cos(theta), np.sin(theta)

    ix = lambda i: i  # noqa: E731
    iy = lambda i: n + i  # noqa: E731
    ith = lambda i: 2 * n + i  # noqa: E731
    ihx = lambda j: 3 * n + j  # noqa: E731
    ihy = lambda j: 3 * n + (n - 1) + j  # noqa: E731
    size = 5 * n - 2
    Amat = np.zeros((size, size))
    b = np.zeros(size)
    row = 0

    # Force balance (2.26): m xdd_i = f_i + h_i - h_{i-1}.
    for i in range(n):
        Amat[row, ix(i)] = m
        if i < n - 1:
            Amat[row, ihx(i)] -= 1.0
        if i > 0:
            Amat[row, ihx(i - 1)] += 1.0
        b[row] = fx[i]
        row += 1
    for i in range(n):
        Amat[row, iy(i)] = m
        if i < n - 1:
            Amat[row, ihy(i)] -= 1.0
        if i > 0:
            Amat[row, ihy(i - 1)] += 1.0
        b[row] = fy[i]
        row += 1

    # Torque balance (2.30), with u_0 = u_N = 0 and h_0 = h_N = 0:
    # J thdd_i = u_i - u_{i-1} - l s_i (hx_i + hx_{i-1}) + l c_i (hy_i + hy_{i-1}).
    for i in range(n):
        Amat[row, ith(i)] = J
        for j in (i - 1, i):
            if 0 <= j < n - 1:
                Amat[row, ihx(j)] += l * s[i]
                Amat[row, ihy(j)] -= l * c[i]
        torque = 0.0
        if i < n - 1:
            torque += u[i]
        if i > 0:
            torque -= u[i - 1]
        b[row] = torque
        row += 1

    # Joint constraints (2.6) differentiated twice, joint j between links j and j+1.
    for j in range(n - 1):
        k = j + 1
        Amat[row, ix(k)] = 1.0
        Amat[row, ix(j)] = -1.0
        Amat[row, ith(j)] += l * s[j]
        Amat[row, ith(k)] += l * s[k]
        b[row] = -l * c[j] * theta_dot[j] ** 2 - l * c[k] * theta_dot[k] ** 2
        row += 1
    for j in range(n - 1):
        k = j + 1
        Amat[row, iy(k)] = 1.0
        Amat[row, iy(j)] = -1.0
        Amat[row, ith(j)] -= l * c[j]
        Amat[row, ith(k)] -= l * c[k]
        b[row] = -l * s[j] * theta_dot[j] ** 2 - l * s[k] * theta_dot[k] ** 2
        row += 1
    assert row == size

    sol = np.linalg.solve(Amat, b)
    Xdd = sol[0:n]
    Ydd = sol[n : 2 * n]
    theta_ddot = sol[2 * n : 3 * n]
    hx = sol[3 * n : 4 * n - 1]
    hy = sol[4 * n - 1 :]
    p_ddot = np.array([Xdd.mean(), Ydd.mean()])
    x_dot = np.concatenate([theta_dot, p_dot, theta_ddot, p_ddot])
    return dict(
        x_dot=x_dot,
        h_x=hx,
        h_y=hy,
        Xdd=Xdd,
        Ydd=Ydd,
        Xd=Xd,
        Yd=Yd,
        f_x=fx,
        f_y=fy,
    )


def dynamics(robot: RefRobot, x, u):
    return solve_dynamics(robot, x, u)["x_dot"]


def constraint_forces(robot: RefRobot, x, u):
    out = solve_dynamics(robot, x, u)
    return out["h_x"], out["h_y"]


# ----------------------------------------------------------------------------------------
# Energy, momentum, power
# ----------------------------------------------------------------------------------------


def kinetic_energy(robot: RefRobot, x):
    theta, _, theta_dot, p_dot = split_state(x, robot.n_links)
    Xd, Yd = link_velocities_chain(theta, theta_dot, p_dot, robot.half_length)
    return float(np.sum(0.5 * robot.mass * (Xd**2 + Yd**2)) + np.sum(0.5 * robot.J * theta_dot**2))


def linear_momentum(robot: RefRobot, x):
    _, _, _, p_dot = split_state(x, robot.n_links)
    return robot.n_links * robot.mass * p_dot


def angular_momentum(robot: RefRobot, x):
    """About the global origin: sum m (x ydot - y xdot) + J thd."""
    theta, p, theta_dot, p_dot = split_state(x, robot.n_links)
    X, Y = link_positions_chain(theta, p, robot.half_length)
    Xd, Yd = link_velocities_chain(theta, theta_dot, p_dot, robot.half_length)
    return float(np.sum(robot.mass * (X * Yd - Y * Xd)) + np.sum(robot.J * theta_dot))


def angular_momentum_scale(robot: RefRobot, x):
    """Sum of the magnitudes of the terms of the angular momentum (a tolerance scale)."""
    theta, p, theta_dot, p_dot = split_state(x, robot.n_links)
    X, Y = link_positions_chain(theta, p, robot.half_length)
    Xd, Yd = link_velocities_chain(theta, theta_dot, p_dot, robot.half_length)
    return float(
        np.sum(robot.mass * (np.abs(X * Yd) + np.abs(Y * Xd))) + np.sum(robot.J * np.abs(theta_dot))
    )


def friction_power(robot: RefRobot, x):
    theta, _, theta_dot, p_dot = split_state(x, robot.n_links)
    Xd, Yd = link_velocities_chain(theta, theta_dot, p_dot, robot.half_length)
    fx, fy = friction_forces_from_velocities(theta, Xd, Yd, robot.mass, robot.friction)
    return float(np.sum(fx * Xd + fy * Yd))


def actuator_power(robot: RefRobot, x, u):
    """Power of the joint torques: u_i acts +u_i on link i and -u_i on link i+1."""
    _, _, theta_dot, _ = split_state(x, robot.n_links)
    u = np.asarray(u, dtype=np.float64)
    return float(np.sum(u * theta_dot[:-1]) - np.sum(u * theta_dot[1:]))


def energy_rate(robot: RefRobot, x, x_dot):
    """dE/dt = sum m v.a + J thd thdd, with the link accelerations implied by x_dot."""
    n = robot.n_links
    theta, _, theta_dot, p_dot = split_state(x, n)
    theta_ddot = np.asarray(x_dot[n + 2 : 2 * n + 2], dtype=np.float64)
    p_ddot = np.asarray(x_dot[2 * n + 2 :], dtype=np.float64)
    l = robot.half_length
    Xd, Yd = link_velocities_chain(theta, theta_dot, p_dot, l)
    Xdd, Ydd = link_accelerations_chain(theta, theta_dot, theta_ddot, p_ddot, l)
    return float(
        np.sum(robot.mass * (Xd * Xdd + Yd * Ydd)) + np.sum(robot.J * theta_dot * theta_ddot)
    )


# ----------------------------------------------------------------------------------------
# Joint coordinates and the joint-space model
# ----------------------------------------------------------------------------------------


def to_joint_coordinates(robot: RefRobot, x):
    n = robot.n_links
    theta, p, theta_dot, p_dot = split_state(x, n)
    phi = theta[:-1] - theta[1:]
    phi_dot = theta_dot[:-1] - theta_dot[1:]
    return np.concatenate([phi, [theta[-1]], p, phi_dot, [theta_dot[-1]], p_dot])


def _angles_from_joint(phi, theta_n):
    """theta_N given, theta_i = theta_{i+1} + phi_i (Definition 2.2), walking to the tail."""
    n = len(phi) + 1
    theta = np.zeros(n)
    theta[-1] = theta_n
    for i in range(n - 2, -1, -1):
        theta[i] = theta[i + 1] + phi[i]
    return theta


def from_joint_coordinates(robot: RefRobot, z):
    n = robot.n_links
    z = np.asarray(z, dtype=np.float64)
    assert z.shape == (2 * n + 4,)
    q, qd = z[: n + 2], z[n + 2 :]
    theta = _angles_from_joint(q[: n - 1], q[n - 1])
    theta_dot = _angles_from_joint(qd[: n - 1], qd[n - 1])
    return np.concatenate([theta, q[n:], theta_dot, qd[n:]])


def velocity_jacobian(robot: RefRobot, z):
    """J_q (3N x (N+2)): maps qdot_phi to [Xdot; Ydot; theta_dot] at the configuration of z.

    Built column by column by applying the (linear in velocity) chain-walk velocity map to
    unit generalised velocities, so no finite-difference error is involved.
    """
    n = robot.n_links
    x = from_joint_coordinates(robot, z)
    theta = x[:n]
    Jq = np.zeros((3 * n, n + 2))
    for k in range(n + 2):
        e = np.zeros(n + 2)
        e[k] = 1.0
        theta_dot = _angles_from_joint(e[: n - 1], e[n - 1])
        Xd, Yd = link_velocities_chain(theta, theta_dot, e[n:], robot.half_length)
        Jq[:, k] = np.concatenate([Xd, Yd, theta_dot])
    return Jq


def mass_matrix(robot: RefRobot, z):
    """M_bar of (2.40b) as the kinetic-energy metric: T = 1/2 qdot^T M_bar qdot."""
    n = robot.n_links
    Jq = velocity_jacobian(robot, z)
    weights = np.concatenate([np.full(2 * n, robot.mass), np.full(n, robot.J)])
    return Jq.T @ (weights[:, None] * Jq)


def friction_map(robot: RefRobot, z):
    """G_bar of (2.40d): minus the transposed Jacobian from qdot_phi to [Xdot; Ydot]."""
    n = robot.n_links
    Jq = velocity_jacobian(robot, z)
    return -Jq[: 2 * n, :].T


def input_map(robot: RefRobot):
    """B_bar of (2.40e)."""
    n = robot.n_links
    return np.vstack([np.eye(n - 1), np.zeros((3, n - 1))])


def joint_accelerations(robot: RefRobot, z, u):
    """qdd_phi from the first-principles dynamics, transformed to joint coordinates."""
    n = robot.n_links
    x = from_joint_coordinates(robot, z)
    x_dot = dynamics(robot, x, u)
    z_dot = to_joint_coordinates(robot, x_dot)  # the map is linear, so it maps rates too
    return z_dot[n + 2 :]


def joint_space_model(robot: RefRobot, z):
    """(M_bar, W_bar, G_bar, B_bar, f_R) of (2.39)-(2.40), f_R = [f_x; f_y]."""
    n = robot.n_links
    M = mass_matrix(robot, z)
    G = friction_map(robot, z)
    B = input_map(robot)
    x = from_joint_coordinates(robot, z)
    fx, fy = friction_forces(robot, x)
    fR = np.concatenate([fx, fy])
    u0 = np.zeros(n - 1)
    qdd0 = joint_accelerations(robot, z, u0)
    # (2.39) holds for the true dynamics: M qdd + W + G f_R = B u. With u = 0:
    W = -M @ qdd0 - G @ fR
    return M, W, G, B, fR


def linearising_torque(robot: RefRobot, z, u_bar):
    """(2.44) assembled from the reference joint-space model."""
    n = robot.n_links
    M, W, G, _, fR = joint_space_model(robot, z)
    a = slice(0, n - 1)
    un = slice(n - 1, n + 2)
    M11, M12, M21, M22 = M[a, a], M[a, un], M[un, a], M[un, un]
    rhs1 = W[a] + G[a] @ fR
    rhs2 = W[un] + G[un] @ fR
    M22_inv_M21 = np.linalg.solve(M22, M21)
    M22_inv_rhs2 = np.linalg.solve(M22, rhs2)
    return (M11 - M12 @ M22_inv_M21) @ np.asarray(u_bar) + rhs1 - M12 @ M22_inv_rhs2


def control_affine(robot: RefRobot, z):
    """(f, g) of (2.47)-(2.48), from the reference joint-space model."""
    n = robot.n_links
    z = np.asarray(z, dtype=np.float64)
    M, W, G, _, fR = joint_space_model(robot, z)
    a = slice(0, n - 1)
    un = slice(n - 1, n + 2)
    M21, M22 = M[un, a], M[un, un]
    calA = -np.linalg.solve(M22, W[un] + G[un] @ fR)
    calB = -np.linalg.solve(M22, M21)
    f = np.concatenate([z[n + 2 :], np.zeros(n - 1), calA])
    g = np.vstack([np.zeros((n + 2, n - 1)), np.eye(n - 1), calB])
    return f, g
