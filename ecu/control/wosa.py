"""Weighted one-step-ahead (WOSA) control, chapter 3.

Every WOSA controller and controller-output observer (COO) in the bench is one
of these two solvers.

Linear case (3.1)-(3.15). Euler discretisation (3.3)-(3.6): ``A_bar = I + ts A``,
``B_bar = ts B`` and, for a known exogenous input ``w`` entering as ``E w``,
``E_bar = ts E``. The prediction (3.7)-(3.8) is

    y_hat[k+1] = C A_bar x[k] + C E_bar w[k] + (C B_bar + D) u[k]
               = y_free + G u[k],         G = C B_bar + D

and minimising (3.11) gives (3.14) -> (3.15):

    u[k] = (G^T Q G + R)^-1 G^T Q (y*[k+1] - y_free).

(3.15) as printed expands ``G^T Q G`` as ``(C B_bar)^T Q C B_bar + 2 (C B_bar)^T D
+ D^T D``, which drops Q from the D terms and is dimensionally inconsistent for
MIMO systems; we use the form that follows from (3.14) exactly. With D = 0 it is
the printed (4.23)/(4.28)/(5.39)/(5.47).

Nonlinear case (3.16)-(3.27): ``x[k+1] = x + ts (f(x) + B u)``, so
``y_free = C (x + ts f(x))`` and ``G = ts C B + D``; the same solution follows.

Existence condition (4.24)/(5.23)/(5.40): ``G^T Q G + R`` must be non-singular;
constructors raise `WosaConditionError` when it is not.
"""
from __future__ import annotations

from typing import Callable

import numpy as np


class WosaConditionError(ValueError):
    """(4.24): G^T Q G + R is singular, so the one-step problem has no unique solution."""


def _as2d(m, rows: int | None = None) -> np.ndarray:
    a = np.atleast_2d(np.asarray(m, dtype=float))
    if rows is not None and a.shape[0] != rows and a.shape == (1, rows):
        a = a.T
    return a


def wosa_gain(G, Q, R) -> np.ndarray:
    """K = (G^T Q G + R)^-1 G^T Q, the WOSA gain on (y* - y_free)."""
    G = _as2d(G)
    Q = _as2d(Q)
    R = _as2d(R)
    H = G.T @ Q @ G + R
    if H.shape[0] != H.shape[1] or abs(np.linalg.det(H)) < 1e-300 or np.linalg.cond(H) > 1e14:
        raise WosaConditionError(
            f"WOSA condition (4.24) violated: G^T Q G + R = {H.tolist()} is singular "
            "(no direct one-step path from input to output and R = 0)")
    return np.linalg.solve(H, G.T @ Q)


def euler_discretise(A, ts_s: float, substeps: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(3.5) with N Euler sub-steps of h = ts/N per sample: returns (A_bar, S) with
    A_bar = (I + h A)^N and S = sum_i (I + h A)^i h, so that B_bar = S B (and E_bar = S E).
    N = 1 is the dissertation's A_bar = I + ts A, B_bar = ts B. More sub-steps where one
    Euler step of ts is (nearly) unstable: a lightly damped mode with |lambda| ts ~ 1
    (the half-shaft modes at a 10 ms task) maps to |eig(I + ts A)| ~ 1, an undamped
    discrete model of a damped plant."""
    A = np.asarray(A, dtype=float)
    n = int(substeps)
    if n < 1:
        raise ValueError("substeps must be >= 1")
    h = ts_s / n
    step = np.eye(A.shape[0]) + h * A
    A_bar = np.linalg.matrix_power(step, n)
    S = sum(np.linalg.matrix_power(step, i) for i in range(n)) * h
    return A_bar, S


def _vec(v) -> np.ndarray:
    """``v`` as a float64 vector: an ndarray that is one already as it is, anything else
    through ``np.atleast_1d(np.asarray(v, dtype=float))``."""
    if type(v) is np.ndarray and v.ndim == 1 and v.dtype == np.float64:
        return v
    return np.atleast_1d(np.asarray(v, dtype=float))


def row_dot(row: tuple, x) -> float:
    """sum_j row[j] x[j], left to right from +0.0 (numpy's one-row matrix product)."""
    s = 0.0
    for a, b in zip(row, x):
        s += a * b
    return s


class LinearWosa:
    """WOSA controller for ``x' = A x + B u + E w``, ``y = C x + D u`` (3.1)-(3.15)."""

    def __init__(self, A, B, C, ts_s: float, Q, R, D=None, E=None, substeps: int = 1):
        self.A = _as2d(A)
        n = self.A.shape[0]
        self.B = np.asarray(B, dtype=float).reshape(n, -1)
        self.C = _as2d(C)
        m = self.B.shape[1]
        p = self.C.shape[0]
        self.D = np.zeros((p, m)) if D is None else np.asarray(D, dtype=float).reshape(p, m)
        self.E = None if E is None else np.asarray(E, dtype=float).reshape(n, -1)
        self.ts_s = float(ts_s)
        self.substeps = int(substeps)
        if self.substeps < 1:
            raise ValueError("substeps must be >= 1")
        self.A_bar, acc = euler_discretise(self.A, self.ts_s, self.substeps)     # (3.5)
        self.B_bar = acc @ self.B
        self.E_bar = None if self.E is None else acc @ self.E
        self.G = self.C @ self.B_bar + self.D                  # (3.13)
        self.Q = _as2d(Q)
        self.R = _as2d(R)
        self.K = wosa_gain(self.G, self.Q, self.R)             # (3.15)
        self._CA = self.C @ self.A_bar
        self._CE = None if self.E_bar is None else self.C @ self.E_bar
        # The scalar forms below (`control1`, `predict_state1`) as Python floats: numpy's product
        # of a one-row matrix and a vector sums the products left to right from +0.0, which
        # `row_dot` repeats, so they give the same bits without numpy's per-call cost on vectors
        # of 1 to 7 elements (products with several rows go through BLAS kernels that fuse
        # multiply-adds: those stay numpy).
        self._k1 = float(self.K[0, 0]) if self.K.shape == (1, 1) else None
        self._ca1 = tuple(self._CA[0].tolist()) if p == 1 else None
        self._ce1 = tuple(self._CE[0].tolist()) if p == 1 and self._CE is not None else None
        self._ab1 = float(self.A_bar[0, 0]) if n == 1 else None
        self._bb1 = tuple(self.B_bar[0].tolist()) if n == 1 else None

    def free_response(self, x, w=None) -> np.ndarray:
        """y_free = C A_bar x + C E_bar w: the predicted output with u = 0."""
        y = self._CA @ _vec(x)
        if w is not None and self._CE is not None:
            y = y + self._CE @ _vec(w)
        return y

    def control(self, x, y_ref_next, w=None) -> np.ndarray:
        """u[k] (3.15) for reference y*[k+1]."""
        err = _vec(y_ref_next) - self.free_response(x, w)
        return self.K @ err

    def control1(self, x, y_ref_next: float, w=None) -> float:
        """`control` of a one-output, one-input law (p = m = 1) on Python floats, bit for bit:
        u = K (y* - (C A_bar x + C E_bar w)) (3.15)."""
        if self._k1 is None or self._ca1 is None:
            raise ValueError("control1 needs one output and one input")
        y = row_dot(self._ca1, x)
        if w is not None and self._ce1 is not None:
            y = y + row_dot(self._ce1, w)
        return 0.0 + self._k1 * (y_ref_next - y)

    def predict_state1(self, x0: float, u) -> float:
        """`predict_state` of a one-state model without exogenous input, bit for bit (3.5)."""
        if self._ab1 is None or self.E_bar is not None:
            raise ValueError("predict_state1 needs one state and no exogenous input")
        return (0.0 + self._ab1 * x0) + row_dot(self._bb1, u)

    def predict_state(self, x, u, w=None) -> np.ndarray:
        """x[k+1] (3.5), with the exogenous term where present."""
        x1 = self.A_bar @ _vec(x) + self.B_bar @ _vec(u)
        if w is not None and self.E_bar is not None:
            x1 = x1 + self.E_bar @ _vec(w)
        return x1


class NonlinearWosa:
    """WOSA controller for ``x' = f(x) + B u``, ``y = C x + D u`` (3.16)-(3.27)."""

    def __init__(self, f: Callable[[np.ndarray], np.ndarray], B, C, ts_s: float, Q, R, D=None):
        self.f = f
        self.B = _as2d(B, rows=None)
        if self.B.shape[0] == 1 and self.B.shape[1] > 1:
            self.B = self.B.T
        self.C = _as2d(C)
        p, m = self.C.shape[0], self.B.shape[1]
        self.D = np.zeros((p, m)) if D is None else np.asarray(D, dtype=float).reshape(p, m)
        self.ts_s = float(ts_s)
        self.G = self.ts_s * self.C @ self.B + self.D          # (3.25)
        self.Q = _as2d(Q)
        self.R = _as2d(R)
        self.K = wosa_gain(self.G, self.Q, self.R)             # (3.27)

    def free_response(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return self.C @ (x + self.ts_s * np.asarray(self.f(x), dtype=float))   # (3.21), u = 0

    def control(self, x, y_ref_next) -> np.ndarray:
        """u[k] (3.27)."""
        err = np.atleast_1d(np.asarray(y_ref_next, dtype=float)) - self.free_response(x)
        return self.K @ err


def scalar_wosa_gain(g: float, q: float, r: float) -> float:
    """SISO form of (3.15): k = g q / (g^2 q + r); raises on (4.24)."""
    h = g * g * q + r
    if h == 0.0:
        raise WosaConditionError("WOSA condition (4.24) violated: g^2 Q + R = 0")
    return g * q / h
