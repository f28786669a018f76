"""Smoothing kernels W(r, h) in the support-radius convention.

Every kernel here takes ``h`` as its **support radius**: with q = r/h, W = 0 for q >= 1
(the seed's convention, Monaghan 2005 with the cubic spline rescaled to compact support h).
The default resolution is h = 2·dx, which gives about 12 neighbours in 2D with the cubic spline.

Each kernel is a sum of truncated powers, W(r, h) = σ/h^d Σ_i c_i (a_i − q)_+^{n_i}, which
gives closed forms for every derivative:

- ``w(r, h)``            W
- ``dw_dr(r, h)``        ∂W/∂r
- ``dw_dr_over_r(r, h)`` (∂W/∂r)/r, finite at r = 0 (the Morris et al. 1997 form F_ab)
- ``grad_w(dx, h)``      ∇_a W_ab = (∂W/∂r) x_ab/|x_ab| for x_ab = x_a − x_b, ``[..., d]``
- ``laplacian(r, h)``    ∇²W = ∂²W/∂r² + (d − 1)(∂W/∂r)/r

Kernels:

- ``cubic_spline``: the seed's spline, W = σ/h^d {6q³ − 6q² + 1 (q ≤ ½); 2(1 − q)³ (½ ≤ q ≤ 1)},
  σ = 4/3, 40/(7π), 8/π in 1D, 2D, 3D.
- ``wendland_c2``: Wendland 1995 C2, W = σ/h^d (1 − q)⁴(1 + 4q) in 2D/3D (σ = 7/π, 21/(2π)),
  (1 − q)³(1 + 3q) in 1D (σ = 5/4). Free of the pairing instability (Dehnen & Aly 2012).
- ``quintic_spline``: Morris 1996 quintic with smoothing length s = h/3,
  W = σ_s/s^d [(3 − R)⁵ − 6(2 − R)⁵ + 15(1 − R)⁵]_+ with R = r/s, σ_s = 1/120, 7/(478π), 1/(120π).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax.numpy as jnp

from jaxsph.errors import ConfigError

__all__ = ["KERNELS", "Kernel", "cubic_spline", "get_kernel", "quintic_spline", "wendland_c2"]


@dataclasses.dataclass(frozen=True)
class Kernel:
    """A radial smoothing kernel with compact support h (the support radius).

    Attributes:
      name: kernel name, as accepted by ``Model(kernel=...)``.
      dim: spatial dimension d (1, 2 or 3).
      sigma: normalisation constant σ in W = σ/h^d f(q).
      terms: ``((c_i, a_i, n_i), ...)`` with f(q) = Σ c_i (a_i − q)_+^{n_i}.
    """

    name: str
    dim: int
    sigma: float
    terms: tuple[tuple[float, float, int], ...]

    def _f(self, q, order: int):
        """Order-th derivative of f(q) = Σ c (a − q)_+^n with respect to q."""
        total = jnp.zeros_like(q)
        for c, a, n in self.terms:
            factor = c * math.perm(n, order) * (-1.0) ** order
            if n - order > 0:
                total = total + factor * jnp.maximum(a - q, 0.0) ** (n - order)
            else:
                total = total + factor * (q < a).astype(q.dtype)
        return total

    def _norm(self, h, extra_power: int):
        return self.sigma / h ** (self.dim + extra_power)

    @staticmethod
    def _q(r, h):
        # One reciprocal of the scalar h, then a product per pair (a division per pair costs more).
        return r * (1.0 / h)

    def w(self, r, h):
        """W(r, h) for distance r >= 0 and support radius h; same shape as r."""
        q = self._q(r, h)
        return self._norm(h, 0) * self._f(q, 0)

    def dw_dr(self, r, h):
        """∂W/∂r (≤ 0), same shape as r."""
        q = self._q(r, h)
        return self._norm(h, 1) * self._f(q, 1)

    def d2w_dr2(self, r, h):
        """∂²W/∂r², same shape as r."""
        q = self._q(r, h)
        return self._norm(h, 2) * self._f(q, 2)

    def dw_dr_over_r(self, r, h):
        """(∂W/∂r)/r, finite at r = 0 where it tends to ∂²W/∂r²(0)."""
        q = self._q(r, h)
        # f'(q)/q has a finite limit f''(0) at q = 0 because f'(0) = 0 for all kernels here;
        # below q_small use its Taylor series so that the value and its gradient stay finite.
        q_small = jnp.sqrt(jnp.finfo(q.dtype).eps)
        q_safe = jnp.where(q < q_small, q_small, q)
        near = self._f(jnp.zeros_like(q), 2) + 0.5 * q * self._f(jnp.zeros_like(q), 3)
        ratio = jnp.where(q < q_small, near, self._f(q_safe, 1) / q_safe)
        return self._norm(h, 2) * ratio

    def grad_w(self, dx, h):
        """∇_a W(|x_ab|, h) for x_ab = ``dx`` of shape ``[..., d]``; zero at dx = 0."""
        r = jnp.sqrt(jnp.sum(dx * dx, axis=-1))
        return self.dw_dr_over_r(r, h)[..., None] * dx

    def laplacian(self, r, h):
        """∇²W = ∂²W/∂r² + (d − 1)(∂W/∂r)/r, same shape as r."""
        return self.d2w_dr2(r, h) + (self.dim - 1) * self.dw_dr_over_r(r, h)


def _check_dim(dim, name):
    if dim not in (1, 2, 3):
        raise ConfigError(f"{name}: dim must be 1, 2 or 3, got {dim!r}")


def cubic_spline(dim: int = 2) -> Kernel:
    """The seed's cubic spline with support radius h.

    W = σ/h^d {6q³ − 6q² + 1 for q ≤ ½; 2(1 − q)³ for ½ ≤ q ≤ 1; 0 for q > 1},
    written as 2(1 − q)³_+ − 8(½ − q)³_+; σ = 4/3, 40/(7π), 8/π for d = 1, 2, 3.

    Raises:
      ConfigError: dim not in (1, 2, 3).
    """
    _check_dim(dim, "cubic_spline")
    sigma = {1: 4.0 / 3.0, 2: 40.0 / (7.0 * math.pi), 3: 8.0 / math.pi}[dim]
    return Kernel("cubic_spline", dim, sigma, ((2.0, 1.0, 3), (-8.0, 0.5, 3)))


def wendland_c2(dim: int = 2) -> Kernel:
    """Wendland C2 kernel with support radius h.

    2D/3D: W = σ/h^d (1 − q)⁴(1 + 4q) = σ/h^d [5(1 − q)⁴ − 4(1 − q)⁵], σ = 7/π, 21/(2π).
    1D:    W = σ/h (1 − q)³(1 + 3q) = σ/h [4(1 − q)³ − 3(1 − q)⁴], σ = 5/4.

    Raises:
      ConfigError: dim not in (1, 2, 3).
    """
    _check_dim(dim, "wendland_c2")
    if dim == 1:
        return Kernel("wendland_c2", 1, 5.0 / 4.0, ((4.0, 1.0, 3), (-3.0, 1.0, 4)))
    sigma = {2: 7.0 / math.pi, 3: 21.0 / (2.0 * math.pi)}[dim]
    return Kernel("wendland_c2", dim, sigma, ((5.0, 1.0, 4), (-4.0, 1.0, 5)))


def quintic_spline(dim: int = 2) -> Kernel:
    """Morris (1996) quintic spline with support radius h (smoothing length s = h/3).

    W = σ_s/s^d [(3 − R)⁵_+ − 6(2 − R)⁵_+ + 15(1 − R)⁵_+], R = r/s = 3q,
    σ_s = 1/120, 7/(478π), 1/(120π); here rewritten as σ/h^d Σ c (a − q)⁵_+ with
    σ = 3^d · 3⁵ · σ_s and a = 1, 2/3, 1/3.

    Raises:
      ConfigError: dim not in (1, 2, 3).
    """
    _check_dim(dim, "quintic_spline")
    sigma_s = {1: 1.0 / 120.0, 2: 7.0 / (478.0 * math.pi), 3: 1.0 / (120.0 * math.pi)}[dim]
    sigma = sigma_s * 3.0**dim * 3.0**5
    return Kernel(
        "quintic_spline", dim, sigma, ((1.0, 1.0, 5), (-6.0, 2.0 / 3.0, 5), (15.0, 1.0 / 3.0, 5))
    )


KERNELS: dict[str, Callable[[int], Kernel]] = {
    "cubic_spline": cubic_spline,
    "wendland_c2": wendland_c2,
    "quintic_spline": quintic_spline,
}


def get_kernel(name: str, dim: int) -> Kernel:
    """The kernel called ``name`` in ``dim`` dimensions.

    Raises:
      ConfigError: unknown name (the message lists the valid ones) or bad dim.
    """
    if name not in KERNELS:
        raise ConfigError(f"kernel: unknown kernel {name!r}; valid kernels are {sorted(KERNELS)}")
    return KERNELS[name](dim)
