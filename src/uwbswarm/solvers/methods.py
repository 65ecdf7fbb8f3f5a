"""The names of the per-epoch methods (kept apart from the solvers so that the CLI can list them cheaply)."""

from __future__ import annotations

from uwbswarm.choice import Choice

__all__ = ["Method"]


class Method(Choice):
    """Positioning method; accepts its string value (``"gn"``, ``"closed-form"`` ...)."""

    __label__ = "method"

    LLS = "lls"
    ANCHOR_REF = "anchor-ref"
    WLS = "wls"
    CLOSED_FORM = "closed-form"
    GN = "gn"
    ROBUST = "robust"
    AUTO = "auto"

    @classmethod
    def normalise(cls, text: str) -> str:
        """Lower-case; ``_`` also stands for ``-`` (``closed_form``)."""
        return text.strip().lower().replace("_", "-")
