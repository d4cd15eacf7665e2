"""The kinematics of the Shape Matching Element Method (docs/design.md sections 6 to 9).

- :mod:`.weights`: sparse blending weights and the math every weighting scheme shares
- :mod:`.proximity`: closest points and ray distances between rest points and parts
- :mod:`.rest`: the preprocessed rest geometry (samples, tessellation, ray caster)
- :mod:`.fitting`: hierarchical shape-matching fits, the sparse operator ``Pi``
- :mod:`.deformation`: the deformation map ``Gamma`` and its gradient ``G``
- :mod:`.visibility`: the fit without the motions the deformation map does not carry
- :mod:`.coupling`: the error-term operators (the held parts' moments)
- :mod:`.surface_fit`: the written surface, each part's least-squares NURBS fit of the deformation map

The pipeline that runs them is :mod:`smem_core.pipeline`.
"""
from .deformation import expand_gamma, expand_gradient, gamma_matrix, gradient_matrix, operators
from .fitting import Fit, build_fit, monomial_gradients, monomials, n_monomials, origin_centers, part_lengths
from .weights import BlendingWeights, blend, distance_weights, normalise_closed_form

__all__ = [
    "BlendingWeights",
    "Fit",
    "blend",
    "build_fit",
    "distance_weights",
    "expand_gamma",
    "expand_gradient",
    "gamma_matrix",
    "gradient_matrix",
    "monomial_gradients",
    "monomials",
    "n_monomials",
    "normalise_closed_form",
    "operators",
    "origin_centers",
    "part_lengths",
]
