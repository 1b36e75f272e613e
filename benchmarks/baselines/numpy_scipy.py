r"""The closed loop of chapter 2 written directly in NumPy and integrated with SciPy.

This is the program a lab writes without a dedicated simulator: the matrices of Sect. 2.3
are built once per link count, and every right-hand-side evaluation forms
$\mathbf M_\theta$ and $\mathbf W$ (2.34), the friction forces (2.25) or (2.19), the
joint-space model $\bar{\mathbf M}, \bar{\mathbf W}, \bar{\mathbf G}$ (2.40), computes the
torques of the linearising controller (2.44) from the partition (2.41) with
`np.linalg.solve`, and then solves (2.33a) for $\ddot\theta$ to give $\dot{\mathbf x}$ of
(2.35). One rollout at a time, with `scipy.integrate.solve_ivp`.

It shares no code with `jaxsnake`, so agreement between the two is an independent check.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from scipy.integrate import solve_ivp

__all__ = ["Rollout", "constant_matrices", "closed_loop", "simulate", "simulate_many"]


@dataclasses.dataclass(frozen=True)
class Rollout:
    """Parameters of one rollout: robot, friction, lateral-undulation gait, PD gains.

    `friction` is "viscous" (uses `ct`, `cn`) or "coulomb" (uses `mu_t`, `mu_n`, `g` and
    `smoothing`; the sign function is replaced by tanh(v / smoothing) when it is given).
    """

    n_links: int
    half_length: float
    mass: float
    amplitude: float
    angular_frequency: float
    phase_shift: float
    offset: float = 0.0
    kp: float = 20.0
    kd: float = 5.0
    friction: str = "viscous"
    ct: float = 1.0
    cn: float = 10.0
    mu_t: float = 0.1
    mu_n: float = 1.0
    g: float = 9.81
    smoothing: float | None = None
    inertia: float | None = None

    @property
    def J(self) -> float:
        return self.mass * self.half_length**2 / 3 if self.inertia is None else self.inertia


@functools.cache
def constant_matrices(n: int) -> dict[str, np.ndarray]:
    """A, D, e, K, V, H of Sect. 2.3 and (2.34c)-(2.34d), (2.37)."""
    A = np.eye(n - 1, n) + np.eye(n - 1, n, k=1)
    D = np.eye(n - 1, n) - np.eye(n - 1, n, k=1)
    DDT_inv = np.linalg.inv(D @ D.T)
    return {
        "A": A,
        "D": D,
        "e": np.ones(n),
        "K": A.T @ DDT_inv @ D,
        "V": A.T @ DDT_inv @ A,
        "H": np.triu(np.ones((n, n))),
    }


def _friction(r: Rollout, theta, X_dot, Y_dot):
    """Global friction forces (f_x, f_y): (2.25) for viscous, (2.19) for Coulomb."""
    c, s = np.cos(theta), np.sin(theta)
    if r.friction == "viscous":
        fx = -(r.ct * c**2 + r.cn * s**2) * X_dot - (r.ct - r.cn) * s * c * Y_dot
        fy = -(r.ct - r.cn) * s * c * X_dot - (r.ct * s**2 + r.cn * c**2) * Y_dot
        return fx, fy
    v_t = c * X_dot + s * Y_dot
    v_n = -s * X_dot + c * Y_dot
    sgn = np.sign if r.smoothing is None else (lambda v: np.tanh(v / r.smoothing))
    f_t = -r.mass * r.g * r.mu_t * sgn(v_t)
    f_n = -r.mass * r.g * r.mu_n * sgn(v_n)
    return c * f_t - s * f_n, s * f_t + c * f_n


def _reference(r: Rollout, t: float):
    i = np.arange(r.n_links - 1)
    arg = r.angular_frequency * t + i * r.phase_shift
    w = r.angular_frequency
    return (
        r.amplitude * np.sin(arg) + r.offset,
        r.amplitude * w * np.cos(arg),
        -r.amplitude * w**2 * np.sin(arg),
    )


def closed_loop(t: float, x: np.ndarray, r: Rollout) -> tuple[np.ndarray, np.ndarray]:
    """(x_dot, u) of the closed loop under the linearising PD controller.

    u from (2.44) with the joint-space model (2.39)-(2.41); x_dot from (2.33)-(2.35).
    """
    n = r.n_links
    mats = constant_matrices(n)
    D, K, V, H, e = mats["D"], mats["K"], mats["V"], mats["H"], mats["e"]
    l, m, J = r.half_length, r.mass, r.J
    theta, p_dot = x[:n], x[2 * n + 2 :]
    theta_dot = x[n + 2 : 2 * n + 2]
    S, C = np.diag(np.sin(theta)), np.diag(np.cos(theta))

    # Link velocities (2.12) and friction (2.25)/(2.19).
    X_dot = l * K.T @ S @ theta_dot + e * p_dot[0]
    Y_dot = -l * K.T @ C @ theta_dot + e * p_dot[1]
    fx, fy = _friction(r, theta, X_dot, Y_dot)
    f_R = np.concatenate([fx, fy])

    # (2.34a)-(2.34b).
    M_theta = J * np.eye(n) + m * l**2 * (S @ V @ S + C @ V @ C)
    W = m * l**2 * (S @ V @ C - C @ V @ S)

    # Joint-space model (2.40b)-(2.40d).
    M_bar = np.zeros((n + 2, n + 2))
    M_bar[:n, :n] = H.T @ M_theta @ H
    M_bar[n:, n:] = n * m * np.eye(2)
    W_bar = np.concatenate([H.T @ W @ theta_dot**2, np.zeros(2)])
    G_bar = np.zeros((n + 2, 2 * n))
    G_bar[:n, :n] = -l * H.T @ S @ K
    G_bar[:n, n:] = l * H.T @ C @ K
    G_bar[n, :n] = -e
    G_bar[n + 1, n:] = -e

    # Partition (2.41): actuated q_a = phi (first N-1), unactuated q_u = [theta_N, p].
    a, u_ = slice(0, n - 1), slice(n - 1, n + 2)
    M11, M12, M21, M22 = M_bar[a, a], M_bar[a, u_], M_bar[u_, a], M_bar[u_, u_]
    rest = W_bar + G_bar @ f_R

    # PD on the joint angles, then the linearising controller (2.44).
    phi, phi_dot = D @ theta, D @ theta_dot
    phi_ref, phi_ref_dot, phi_ref_ddot = _reference(r, t)
    u_bar = phi_ref_ddot + r.kd * (phi_ref_dot - phi_dot) + r.kp * (phi_ref - phi)
    u = (
        (M11 - M12 @ np.linalg.solve(M22, M21)) @ u_bar
        + rest[a]
        - M12 @ np.linalg.solve(M22, rest[u_])
    )

    # (2.33a) solved for theta_ddot, (2.33b) for p_ddot.
    rhs = D.T @ u - W @ theta_dot**2 + l * S @ K @ fx - l * C @ K @ fy
    theta_ddot = np.linalg.solve(M_theta, rhs)
    p_ddot = np.array([e @ fx, e @ fy]) / (n * m)
    return np.concatenate([theta_dot, p_dot, theta_ddot, p_ddot]), u


def simulate(
    r: Rollout,
    t1: float,
    *,
    x0: np.ndarray | None = None,
    t_eval=None,
    method: str = "RK45",
    rtol: float = 1e-6,
    atol: float = 1e-8,
):
    """One rollout from `x0` (default: at rest, straight, at the origin) to `t1`.

    **Returns:** the `scipy.integrate.solve_ivp` result (`.y` has shape `(2N+4, T)`).
    """
    n = r.n_links
    x0 = np.zeros(2 * n + 4) if x0 is None else np.asarray(x0, dtype=np.float64)
    result = solve_ivp(
        lambda t, x: closed_loop(t, x, r)[0],
        (0.0, t1),
        x0,
        method=method,
        rtol=rtol,
        atol=atol,
        t_eval=t_eval,
    )
    if not result.success:
        raise RuntimeError(f"solve_ivp failed: {result.message}")
    return result


def simulate_many(rollouts, t1: float, **kwargs) -> tuple[np.ndarray, np.ndarray]:
    """Final states of many rollouts, one after another.

    **Returns:** `(x_final, nfev)`: shape `(B, 2N+4)` and the number of right-hand-side
    evaluations of each rollout.
    """
    finals, nfev = [], []
    for r in rollouts:
        result = simulate(r, t1, **kwargs)
        finals.append(result.y[:, -1])
        nfev.append(result.nfev)
    return np.stack(finals), np.asarray(nfev)
