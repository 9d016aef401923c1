"""Reduced-rank (Hilbert-space) bases for stationary kernels (Solin & Sarkka, 2020).

A stationary kernel on a bounded domain is approximated by the first M Laplacian
eigenfunctions of that domain, ``k(x, x') ~ sum_j S(sqrt(lambda_j)) phi_j(x) phi_j(x')``,
with ``S`` the kernel's spectral density.  A basis object has ``M`` functions, evaluates them
(and their derivatives) with ``basis(x, derivative)`` and gives the frequencies ``sqrt(lambda_j)``
at which the spectral density weighs them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HilbertBasis:
    """Laplacian eigenfunctions on ``[center - half_width, center + half_width]`` (Dirichlet).

    ``phi_j(x) = sin(pi j (x - center + half_width) / (2 half_width)) / sqrt(half_width)``
    with eigenvalues ``lambda_j = (pi j / (2 half_width))^2``, j = 1..M.
    """

    center: float
    half_width: float
    M: int

    @property
    def frequencies(self) -> np.ndarray:
        return np.pi * np.arange(1, self.M + 1) / (2 * self.half_width)

    def __call__(self, x, derivative: int = 0) -> np.ndarray:
        """``(x.size, M)`` values of ``d^derivative phi_j / dx^derivative`` (zero outside the domain).

        ``sin(j a)`` and ``cos(j a)`` come from one ``sin a, cos a`` pair by the angle-addition
        recurrence (a rotation per column: its round-off grows like ``j eps``, below 1e-13 for
        j <= 256), several times faster than evaluating ``M`` sines per sample.
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        om = self.frequencies
        a = (x - self.center + self.half_width) * om[0]
        s1, c1 = np.sin(a), np.cos(a)
        S = np.empty((self.M, x.size))
        C = np.empty((self.M, x.size))
        S[0], C[0] = s1, c1
        tmp = np.empty(x.size)
        for j in range(1, self.M):
            np.multiply(S[j - 1], c1, out=S[j])
            np.multiply(C[j - 1], s1, out=tmp)
            S[j] += tmp
            np.multiply(C[j - 1], c1, out=C[j])
            np.multiply(S[j - 1], s1, out=tmp)
            C[j] -= tmp
        d = derivative % 4
        base = (S, C, S, C)[d]
        sign = (1.0, 1.0, -1.0, -1.0)[d]
        scale = sign / np.sqrt(self.half_width) * om**derivative
        out = base.T * scale[None, :]
        outside = np.abs(x - self.center) > self.half_width
        if outside.any():
            out[outside] = 0.0
        return out

    @classmethod
    def for_data(cls, rho, length_scale: float, *, boundary: float = 1.5, accuracy: float = 1.0,
                 min_M: int = 8, max_M: int = 256) -> "HilbertBasis":
        """Domain and size from the data's rho range and a length scale.

        Following the accuracy study of Riutort-Mayol et al. (2023): the boundary
        factor ``c = half_width / S`` (S = half the data range) is at least
        ``max(boundary, 3.2 l / S)`` and ``M >= 1.75 c S / l``.  ``accuracy > 1`` widens the
        domain by ``sqrt(accuracy)`` and multiplies M by ``accuracy`` (both error sources shrink).
        """
        lo, hi = float(np.min(rho)), float(np.max(rho))
        S = max((hi - lo) / 2, 1e-12)
        c = max(boundary, 3.2 * length_scale / S) * np.sqrt(max(accuracy, 1.0))
        M = int(np.ceil(accuracy * 1.75 * c * S / length_scale)) + 2
        return cls(center=(lo + hi) / 2, half_width=c * S, M=int(np.clip(M, min_M, max_M)))

    def adequate_for(self, rho, length_scale: float, accuracy: float = 1.0) -> bool:
        want = HilbertBasis.for_data(rho, length_scale, accuracy=accuracy, max_M=10**6)
        return self.half_width >= 0.8 * want.half_width and self.M >= 0.8 * min(want.M, 256)
