"""The Rosenbrock tableaus of `ClosedLoopRosenbrock`
(`jaxsnake._solvers.closed_loop_rosenbrock`): Rodas5P
(order 5, eight stages) and ROS34PW2 (order 3, four stages), in the transformed form of
Hairer and Wanner that its stages read.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TABLEAUS", "Tableau"]


class Tableau:
    r"""A Rosenbrock method in the transformed form of Hairer and Wanner (*Solving ODEs
    II*, IV.7.25), which needs no products with $\mathbf A$:

    $(\mathbf I/(\gamma h) - \mathbf A)\,u_i = f(t_0 + c_i h, y_0 + \sum_{j<i} a_{ij}u_j)
    + \sum_{j<i} (C_{ij}/h)\,u_j + d_i h\,\partial f/\partial t$,
    $y_1 = y_0 + \sum_i m_i u_i$, error estimate $\sum_i e_i u_i$; dense output
    $y(t_0 + \vartheta h) = (1-\vartheta)y_0 + \vartheta y_1
    + \vartheta(1-\vartheta)\sum_k \vartheta^k \sum_i H_{ki}u_i$ (when `dense` is given).
    """

    def __init__(self, name, order, gamma, c, d, a, C, m, m_error, dense=None):
        self.name = name
        self.order = order
        self.gamma = float(gamma)
        self.c = np.asarray(c, dtype=np.float64)
        self.d = np.asarray(d, dtype=np.float64)
        self.a = np.asarray(a, dtype=np.float64)
        self.C = np.asarray(C, dtype=np.float64)
        self.m = np.asarray(m, dtype=np.float64)
        self.m_error = np.asarray(m_error, dtype=np.float64)
        self.dense = None if dense is None else np.asarray(dense, dtype=np.float64)
        self.stages = len(self.m)

    @classmethod
    def from_alpha_gamma(cls, name, order, alpha, gamma, b, b_hat):
        r"""From the untransformed coefficients $(\alpha, \Gamma, b, \hat b)$ (IV.7.4):
        $a = \alpha\Gamma^{-1}$, $C = \mathrm{diag}(\gamma^{-1}) - \Gamma^{-1}$,
        $m = b\Gamma^{-1}$, $d_i = \sum_j\gamma_{ij}$."""
        alpha, gamma_matrix = np.asarray(alpha), np.asarray(gamma)
        b, b_hat = np.asarray(b), np.asarray(b_hat)
        diagonal = np.diag(gamma_matrix)
        inverse = np.linalg.inv(gamma_matrix)
        return cls(
            name,
            order,
            gamma=diagonal[0],
            c=alpha.sum(axis=1),
            d=gamma_matrix.sum(axis=1),
            a=alpha @ inverse,
            C=np.diag(1.0 / diagonal) - inverse,
            m=b @ inverse,
            m_error=(b - b_hat) @ inverse,
        )


def _lower(rows, size):
    """A strictly lower triangular `size` x `size` matrix from its rows' leading entries."""
    matrix = np.zeros((size, size))
    for i, row in enumerate(rows, start=1):
        matrix[i, : len(row)] = row
    return matrix


def _rodas5p() -> Tableau:
    # Steinebach, "Construction of Rosenbrock-Wanner method Rodas5P and numerical
    # benchmarks within the Julia Differential Equations package", BIT 63 (2023).
    a = _lower(
        [
            [3.0],
            [2.849394379747939, 0.45842242204463923],
            [-6.954028509809101, 2.489845061869568, -10.358996098473584],
            [2.8029986275628964, 0.5072464736228206, -0.3988312541770524, -0.04721187230404641],
            [-7.502846399306121, 2.561846144803919, -11.627539656261098, -0.18268767659942256,
             0.030198172008377946],
        ],
        8,
    )  # fmt: skip
    # Stages 7 and 8 start from the value of stage 6 plus its own increment, and so on:
    # the method is stiffly accurate, and its last increment is the error estimate.
    a[6, :6] = np.append(a[5, :5], 1.0)
    a[7, :7] = np.append(a[6, :6], 1.0)
    C = _lower(
        [
            [-14.155112264123755],
            [-17.97296035885952, -2.859693295451294],
            [147.12150275711716, -1.41221402718213, 71.68940251302358],
            [165.43517024871676, -0.4592823456491126, 42.90938336958603, -5.961986721573306],
            [24.854864614690072, -3.0009227002832186, 47.4931110020768, 5.5814197821558125,
             -0.6610691825249471],
            [30.91273214028599, -3.1208243349937974, 77.79954646070892, 34.28646028294783,
             -19.097331116725623, -28.087943162872662],
            [37.80277123390563, -3.2571969029072276, 112.26918849496327, 66.9347231244047,
             -40.06618937091002, -54.66780262877968, -9.48861652309627],
        ],
        8,
    )  # fmt: skip
    dense = [
        [25.948786856663858, -2.5579724845846235, 10.433815404888879, -2.3679251022685204,
         0.524948541321073, 1.1241088310450404, 0.4272876194431874, -0.17202221070155493],
        [-9.91568850695171, -0.9689944594115154, 3.0438037242978453, -24.495224566215796,
         20.176138334709044, 15.98066361424651, -6.789040303419874, -6.710236069923372],
        [11.419903575922262, 2.8879645146136994, 72.92137995996029, 80.12511834622643,
         -52.072871366152654, -59.78993625266729, -0.15582684282751913, 4.883087185713722],
    ]  # fmt: skip
    return Tableau(
        "rodas5p",
        5,
        gamma=0.21193756319429014,
        c=[0.0, 0.6358126895828704, 0.4095798393397535, 0.9769306725060716,
           0.4288403609558664, 1.0, 1.0, 1.0],
        d=[0.21193756319429014, -0.42387512638858027, -0.3384627126235924,
           1.8046452872882734, 2.325825639765069, 0.0, 0.0, 0.0],
        a=a,
        C=C,
        m=np.append(a[7, :7], 1.0),
        m_error=np.eye(8)[7],
        dense=dense,
    )  # fmt: skip


def _ros34pw2() -> Tableau:
    # Rang and Angermann, "New Rosenbrock W-methods of order 3 for partial
    # differential algebraic equations of index 1", BIT 45 (2005): four stages, order 3
    # for any matrix in place of the Jacobian, embedded order 2, L-stable.
    return Tableau.from_alpha_gamma(
        "ros34pw2",
        3,
        alpha=_lower(
            [[8.7173304301691801e-01], [8.4457060015369423e-01, -1.1299064236484185e-01],
             [0.0, 0.0, 1.0]],
            4,
        ),
        gamma=_lower(
            [[-8.7173304301691801e-01], [-9.0338057013044082e-01, 5.4180672388095326e-02],
             [2.4212380706095346e-01, -1.2232505839045147e00, 5.4526025533510214e-01]],
            4,
        )
        + 4.3586652150845900e-01 * np.eye(4),
        b=[2.4212380706095346e-01, -1.2232505839045147e00, 1.5452602553351020e00,
           4.3586652150845900e-01],
        b_hat=[3.7810903145819369e-01, -9.6042292212423178e-02, 0.5, 2.1793326075422950e-01],
    )  # fmt: skip


TABLEAUS = {t.name: t for t in (_rodas5p(), _ros34pw2())}
