"""CCIL's evaluation-time LQR (spec section 5): predicted poses -> a smooth trajectory from the true ego state.

Dynamics, a chain of integrators per axis with D = dt I3 and no Taylor factors [C]:

    state s = (p, v, a) = (x, y, psi, vx, vy, omega, ax, ay, alpha),  control u = jerk (jx, jy, jpsi)
    p' = p + D v + D^2 a + D^3 u
    v' = v + D a + D^2 u
    a' = a + D u

Cost over the horizon t = 1..T (controls u_0..u_{T-1}), targets phat_t = the predicted poses:

    J = sum_t (x-xhat)^2 + (y-yhat)^2 + w_psi (psi-psihat)^2 + w_omega omega^2 + w_a (ax^2 + ay^2)
              + w_alpha alpha^2 + w_j (jx^2 + jy^2) + w_jpsi jpsi^2

solved exactly by one backward Riccati pass (value V_t(s) = s'P_t s + 2 p_t's) and a forward roll-out.
Controls are unbounded (the spec's +-1000 bound never binds at these scales).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STATE_DIM, CONTROL_DIM = 9, 3


@dataclass(frozen=True)
class LQRWeights:
    """The cost weights: the spec's [C] except w_acc = 0.01 instead of 0.1 (highway-env's tight roundabout; see
    `CCILConfig`'s docstring). `CCILConfig`'s `lqr_w_*` fields default to these."""

    w_psi: float = 1.0
    w_omega: float = 0.1
    w_acc: float = 0.01
    w_alpha: float = 0.1
    w_jerk: float = 0.01
    w_jerk_psi: float = 1e-6


def lqr_matrices(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(A (9, 9), B (9, 3)) of the integrator chain above."""
    I3, D = np.eye(3), dt * np.eye(3)
    Z = np.zeros((3, 3))
    A = np.block([[I3, D, D @ D], [Z, I3, D], [Z, Z, I3]])
    B = np.vstack([D @ D @ D, D @ D, D])
    return A, B


def lqr_costs(weights: LQRWeights) -> tuple[np.ndarray, np.ndarray]:
    """(Q (9, 9), R (3, 3)): the diagonal state and control cost matrices of J."""
    w = weights
    Q = np.diag([1.0, 1.0, w.w_psi, 0.0, 0.0, w.w_omega, w.w_acc, w.w_acc, w.w_alpha])
    R = np.diag([w.w_jerk, w.w_jerk, w.w_jerk_psi])
    return Q, R


def lqr_smooth(targets: np.ndarray, x0: np.ndarray, dt: float = 0.1,
               weights: LQRWeights = LQRWeights()) -> np.ndarray:
    """The states (..., T, 9) minimising J from `x0` (..., 9) for target poses `targets` (..., T, 3).

    Poses are (x, y, psi) in any planar frame shared by `x0` and `targets`; the headings must be continuous
    (unwrapped) along the horizon and with x0's. Batched over leading dimensions.
    """
    targets = np.asarray(targets, dtype=np.float64)
    x0 = np.asarray(x0, dtype=np.float64)
    if targets.ndim < 2 or targets.shape[-1] != 3 or x0.shape[-1] != STATE_DIM or \
            x0.shape[:-1] != targets.shape[:-2]:
        raise ValueError(f"targets must be (..., T, 3) and x0 (..., 9) with the same leading dims, "
                         f"got {targets.shape} and {x0.shape}")
    A, B = lqr_matrices(dt)
    Q, R = lqr_costs(weights)
    T = targets.shape[-2]
    ref = np.zeros((*targets.shape[:-1], STATE_DIM))
    ref[..., :3] = targets
    lin = -np.einsum("ij,...tj->...ti", Q, ref)  # q_t = -Q r_t, the linear term of the state cost

    P = np.broadcast_to(Q, (*x0.shape[:-1], STATE_DIM, STATE_DIM)).copy()  # V_T
    p = lin[..., T - 1, :].copy()
    gains: list[tuple[np.ndarray, np.ndarray]] = []
    for t in range(T - 1, -1, -1):  # control u_t moves s_t to s_{t+1}
        BtP = np.swapaxes(B, 0, 1) @ P  # (..., 3, 9)
        G = R + BtP @ B
        K = np.linalg.solve(G, BtP @ A)  # (..., 3, 9)
        k = np.linalg.solve(G, (np.swapaxes(B, 0, 1) @ p[..., None]))[..., 0]  # (..., 3)
        gains.append((K, k))
        if t == 0:
            break
        closed = A - B @ K
        P = Q + A.T @ P @ closed
        P = 0.5 * (P + np.swapaxes(P, -1, -2))
        p = lin[..., t - 1, :] + np.einsum("...ji,...j->...i", closed, p)
    states = np.empty((*x0.shape[:-1], T, STATE_DIM))
    s = x0
    for t, (K, k) in enumerate(reversed(gains)):
        u = -np.einsum("...ij,...j->...i", K, s) - k
        s = s @ A.T + u @ B.T
        states[..., t, :] = s
    return states
