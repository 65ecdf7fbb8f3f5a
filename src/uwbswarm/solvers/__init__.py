"""uwbswarm.solvers: per-epoch batched range positioning and the quality of every fix.

Inputs everywhere: anchors (M, 3) in metres and ranges (..., M) (NaN, 0 or negative = missing); outputs a
:class:`FixResult` with the ranges' leading shape. Methods (see :class:`Method` and :func:`solve`):
``lls`` (Zhang et al. Eqs. 1-7), ``anchor-ref`` (the Zhang authors' Code_position), ``wls`` (Eqs. 8-9),
``closed-form`` (constrained two-step WLS), ``gn`` (ML by Levenberg-Marquardt, Xianjia et al. Eq. 2),
``robust`` (IRLS + fault exclusion) and ``auto`` (GN + likelihood-scored fault exclusion with a one-sided
NLOS prior, the default). The per-fix loops are compiled (numba, ``_kernels.py``).
:func:`solve_pose` estimates a rigid body's position and yaw (or full rotation) from several tags.
"""

import lazy_loader

# Names load on first use (the stub __init__.pyi lists them), so importing one part of the package, or
# the CLI, does not pay for all of it (numba, scipy, pandas, gtsam).
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
