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
        x = np.asarray(x, dtype=float)
        om = self.frequencies
        arg = np.outer(x - self.center + self.half_width, om)
        inside = (np.abs(x - self.center) <= self.half_width)[:, None]
        scale = 1 / np.sqrt(self.half_width)
        d = derivative % 4
        base = [np.sin, np.cos, lambda a: -np.sin(a), lambda a: -np.cos(a)][d](arg)
        return np.where(inside, scale * om**derivative * base, 0.0)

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
