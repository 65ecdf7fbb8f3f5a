"""The losses of the joint cluster problem: :class:`uwbswarm.solvers.Loss` without ``auto``.

The cost and IRLS weight of each loss and its 95 %-efficiency constant (in sigmas) are those of
:mod:`uwbswarm.solvers.loss`, so the per-epoch solvers, the joint problem and the tracker share one
definition. The joint problem takes :data:`~uwbswarm.solvers.loss.IRLS_LOSSES` (``l2`` and the
M-estimators): ``auto`` names the per-epoch fault-exclusion pipeline, which has no meaning here.
"""

from __future__ import annotations

from uwbswarm.solvers.loss import LOSS_CONSTANTS, Loss

__all__ = ["DEFAULT_SCALE", "Loss"]

#: Loss constants in sigmas: the solvers' 95 %-efficiency values (l2 has none; 1 is a placeholder).
DEFAULT_SCALE: dict[Loss, float] = {Loss.L2: 1.0} | LOSS_CONSTANTS
