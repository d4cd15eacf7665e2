"""Energies as objects: value, gradient and (optionally PSD-projected) Hessian of the DOFs.

An integrator sums energy terms; a Newton loop is a line
search over their sum. The DOF vector ``q`` is flat, shape (n,) with
``n = 3 N``: the N control points stacked, x, y, z interleaved
(``q.reshape(N, 3)`` gives the points), in model length units. Energies are in
joules when q is in metres and moduli in pascals (generally: modulus units
times length units cubed).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Sequence

import numpy as np
import scipy.sparse as sp


class Energy(ABC):
    """A scalar function of the DOFs q (n,) with its gradient and Hessian."""

    #: True when the Hessian does not depend on q (an integrator may factor it once)
    has_constant_hessian: bool = False

    @abstractmethod
    def value(self, q: np.ndarray) -> float:
        """Energy at q (n,); ``+inf`` where q is outside the energy's domain."""

    @abstractmethod
    def gradient(self, q: np.ndarray) -> np.ndarray:
        """dE/dq, shape (n,)."""

    @abstractmethod
    def hessian(self, q: np.ndarray, project: bool = False) -> sp.csr_matrix:
        """d^2E/dq^2 as an (n, n) CSR matrix; ``project=True``: a positive semi-definite
        approximation for Newton's method (how is up to each energy; document it)."""


class SumEnergy(Energy):
    """The sum of energy terms (all with the same DOFs); each term keeps its own projection."""

    def __init__(self, terms: Sequence[Energy]):
        if not terms:
            raise ValueError("SumEnergy needs at least one term")
        self.terms = list(terms)

    @property
    def has_constant_hessian(self) -> bool:  # type: ignore[override]
        return all(t.has_constant_hessian for t in self.terms)

    def value(self, q: np.ndarray) -> float:
        return float(sum(t.value(q) for t in self.terms))

    def gradient(self, q: np.ndarray) -> np.ndarray:
        out = self.terms[0].gradient(q).copy()
        for t in self.terms[1:]:
            out += t.gradient(q)
        return out

    def hessian(self, q: np.ndarray, project: bool = False) -> sp.csr_matrix:
        out = sp.csr_matrix(self.terms[0].hessian(q, project))
        for t in self.terms[1:]:
            out = out + t.hessian(q, project)
        return sp.csr_matrix(out)
