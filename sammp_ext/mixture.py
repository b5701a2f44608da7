"""The library's one mixture format: an array or tensor ``(..., T, M, 6)`` (no torch here, so
that numpy code reads it too; ``sammp_ext.models.mixture`` has the torch views and checks,
``sammp_ext.trajectories.mixture`` the numpy ones).

Axis -2 indexes the ``M`` Gaussian components, axis -3 the ``T`` forecast steps (any leading
axes, usually ``(B, V)``: scene and vehicle). The last axis holds, in this order,

    [mu_x, mu_y, sigma_x, sigma_y, rho, weight]

in metres, in the batch's ego-centred frame: means ``mu``, standard deviations ``sigma > 0``,
correlation ``|rho| < 1`` (at most ``RHO_LIMIT``) and the component weight; the weights of one
vehicle and step sum to 1. Component ``m`` at step ``k`` and at step ``k + 1`` come from the same
decoder output slot; whether that slot keeps an identity over time depends on the decoder
(``model.means``: accumulated means do, directly decoded ones need not; docs/trajectories.md).
"""

from __future__ import annotations

MU_X, MU_Y, SIGMA_X, SIGMA_Y, RHO, WEIGHT = range(6)
N_PARAMS = 6
FIELDS = ("mu_x", "mu_y", "sigma_x", "sigma_y", "rho", "weight")  # in index order
MEAN = slice(MU_X, MU_Y + 1)
SIGMA = slice(SIGMA_X, SIGMA_Y + 1)

# tanh saturates to exactly 1.0 in float32; this factor keeps 1 - rho**2 >= ~2e-6 > 0.
RHO_LIMIT = 1.0 - 1e-6
