"""Plausibility checks for ANCHOR_FRAME0, the one NLink frame without a checksum.

ANCHOR_FRAME0 ends in a fixed ``0xEE`` tail, so almost any corruption of its 894 payload bytes passes the
frame check. What the format does allow is checking the frame against the module's limits and against the
frame before it. :class:`AnchorScreen` runs these checks, in this order, and names the first that fails:

===============  ==================================================================================
check            a frame fails when
===============  ==================================================================================
``range``        a valid block (id byte not 0xFF) holds a distance beyond the rated range
                 (:attr:`AnchorChecks.max_range_m`, 500 m by default: the LinkTrack's rated ranging
                 distance; the uint16 centimetres of the wire reach 655.35 m)
``block``        the valid-block pattern breaks: a valid block whose role byte is not TAG, or a block
                 valid in both frames whose id byte changed
``node``         the id or role of the outputting node changed
``local_time``   the node's local clock moved backward (a step of 2^31 ms or more, modulo 2^32: the u32
                 wraps), or, once the stream has a cadence, forward by more than
                 ``max(max_gap_ms, max_gap_periods * last step)``; a clock that stands still (a
                 simulator's, a frame builder's) only turns the jump check off
``jump``         a distance (or a position coordinate) of a block valid in both frames moved more than
                 ``max_step_m + max_speed_mps * dt`` from the same tag-anchor pair's previous value
===============  ==================================================================================

``range`` and the role part of ``block`` need no history; a frame that fails them is wrong in itself. The
others compare the frame with the last accepted one (the cadence bound lets a capture of frames a minute
apart, as the Zhang 2025 flight captures are, pass, and still catches a high clock bit flipped in a 50 Hz
stream), and a real stream can break them honestly (a tag that changes id, a clock reset, a capture
paused for a minute, a multipath step). So a frame that fails only against its predecessor is *held*, not
dropped: when the next frame agrees with the held one (passes the same checks against it) both are
accepted and the next frame becomes the reference; when it agrees only with the old reference, the held
frame was the odd one out and is rejected. One corrupted frame therefore costs itself
and nothing else, a real discontinuity costs nothing, and a corrupted first frame cannot lock out the
frames after it (they agree with each other and replace it). At the end of the input a frame still held
is rejected: nothing confirmed it. Should three held frames in a row be dropped because each next frame
agreed with nothing before it, the reference is taken to be what is wrong and the checks restart from the
frame at hand.

What the checks cannot see: a flip in the low bits of a distance (below the jump bound, i.e. within the
ranging noise), in a block that holds no valid tag, in the reserved bytes, the voltage or the system time.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from uwbswarm.errors import ConfigError
from uwbswarm.estimate import RATED_RANGE_M  # the modules' rated range, the default ``range`` limit
from uwbswarm.protocol.linktrack import INVALID_ID, AnchorFrame0
from uwbswarm.protocol.wire import Role

__all__ = ["CHECK_NAMES", "RATED_RANGE_M", "AnchorChecks", "AnchorScreen", "Fate"]

#: The names of the checks, in the order they run.
CHECK_NAMES = ("range", "block", "node", "local_time", "jump")


@dataclass(frozen=True, slots=True)
class AnchorChecks:
    """Limits of the ANCHOR_FRAME0 plausibility checks (module notes).

    Attributes
    ----------
    max_range_m : float
        Largest distance a valid block may hold, metres.
    max_gap_ms : int
        Forward step of the local clock between consecutive frames always allowed, milliseconds.
    max_gap_periods : int
        Forward step allowed, in multiples of the stream's last step (for captures of sparse frames).
    max_step_m : float
        Distance or position change allowed between consecutive frames whatever the time between them,
        metres (ranging noise and multipath steps).
    max_speed_mps : float
        Fastest rate of change of a distance or a position, m/s (UAV speed, both ends moving).
    """

    max_range_m: float = RATED_RANGE_M
    max_gap_ms: int = 1000
    max_gap_periods: int = 8
    max_step_m: float = 2.0
    max_speed_mps: float = 40.0

    def __post_init__(self) -> None:
        for name in ("max_range_m", "max_gap_ms", "max_gap_periods", "max_step_m", "max_speed_mps"):
            value = getattr(self, name)
            if not value > 0:
                raise ConfigError(f"AnchorChecks: field {name!r} is {value!r}; expected a positive number")


class Fate(enum.Enum):
    """What becomes of a frame (or of the frame held before it) after :meth:`AnchorScreen.judge`."""

    NONE = "none"  # no frame was held
    EMIT = "emit"
    HOLD = "hold"
    DROP = "drop"


_TAG = int(Role.TAG)
_WRAP = 1 << 32
_HALF = 1 << 31
_MISSES = 3


def _no_trailer(frame: AnchorFrame0) -> bool:
    return frame.node_id == INVALID_ID and frame.node_role == INVALID_ID and frame.local_time_ms == _WRAP - 1


class AnchorScreen:
    """Run :class:`AnchorChecks` over the ANCHOR_FRAME0 frames of one stream, in stream order.

    Parameters
    ----------
    checks : AnchorChecks

    Attributes
    ----------
    rejected : dict of str to int
        Frames rejected, by the name of the check that failed (:data:`CHECK_NAMES`).
    """

    def __init__(self, checks: AnchorChecks | None = None) -> None:
        self.checks = checks if checks is not None else AnchorChecks()
        self.rejected: dict[str, int] = {}
        self._ref: AnchorFrame0 | None = None
        self._held: AnchorFrame0 | None = None
        self._held_reason = ""
        self._step_ms = 0  # the last step of the local clock between accepted frames (0: none yet)
        self._misses = 0  # held frames dropped in a row because the next frame agreed with nothing

    @property
    def holding(self) -> bool:
        """True while a frame waits for the next one to confirm it."""
        return self._held is not None

    def agrees(self, frame: AnchorFrame0) -> bool:
        """Whether ``frame`` would be emitted at once: no frame is held and it passes every check against
        the reference (changes nothing; :meth:`judge` decides)."""
        ref = self._ref
        if ref is None or self._held is not None or _no_trailer(frame):
            return False
        return not self._against(ref, frame)

    def reject_alone(self, frame: AnchorFrame0) -> str:
        """The checks that need no history: the name of the first that fails (and count it), or ''.

        A frame wrong in itself teaches nothing about the stream: a held frame keeps waiting past it.
        """
        reason = self._alone(frame)
        if reason:
            self._count(reason)
        return reason

    def judge(self, frame: AnchorFrame0) -> tuple[Fate, Fate]:
        """Decide ``frame``, the next ANCHOR_FRAME0 of the stream that passed :meth:`reject_alone`.

        Returns
        -------
        held, this : Fate
            What becomes of the frame held before (NONE when there was none; EMIT or DROP) and of this one
            (EMIT or HOLD). A held frame that is emitted comes before this one.
        """
        held = self._held
        ref = self._ref
        if _no_trailer(frame):
            # Node and clock bytes all 0xFF (frames assembled without them, as a few of the Zhang 2025
            # dataset's are): nothing to check them against; it passes on its blocks, and is no reference.
            if ref is not None and held is None and self._blocks(ref, frame, 0) == "block":
                self._hold(frame, "block")
                return Fate.NONE, Fate.HOLD
            return Fate.NONE, Fate.EMIT
        if ref is None:
            self._ref = frame
            return Fate.NONE, Fate.EMIT
        reason = self._against(ref, frame)
        if held is None:
            if not reason:
                self._advance(ref, frame)
                return Fate.NONE, Fate.EMIT
            self._hold(frame, reason)
            return Fate.NONE, Fate.HOLD
        if not self._against(held, frame):
            # Agrees with the held frame: a real discontinuity (or the reference was the odd one out, a
            # corruption the checks could not see); both are kept.
            self._held = None
            self._advance(held, frame)
            return Fate.EMIT, Fate.EMIT
        if not reason:  # agrees with the reference only: the held frame was the odd one out
            self._count(self._held_reason)
            self._held = None
            self._advance(ref, frame)
            return Fate.DROP, Fate.EMIT
        self._count(self._held_reason)
        self._misses += 1
        if self._misses >= _MISSES:
            # Frame after frame disagrees with everything before it: the reference itself is what is wrong
            # (or the stream breaks the model); start again from this frame rather than lose the stream.
            self._misses = 0
            self._held = None
            self._step_ms = 0
            self._ref = frame
            return Fate.DROP, Fate.EMIT
        self._hold(frame, reason)
        return Fate.DROP, Fate.HOLD

    def finish(self) -> bool:
        """End of the stream: reject a frame still held (True if there was one) and forget the history."""
        held = self._held is not None
        if held:
            self._count(self._held_reason)
        self._ref = None
        self._held = None
        self._step_ms = 0
        self._misses = 0
        return held

    def _advance(self, ref: AnchorFrame0, frame: AnchorFrame0) -> None:
        self._misses = 0
        self._step_ms = (frame.local_time_ms - ref.local_time_ms) % _WRAP
        self._ref = frame

    def _hold(self, frame: AnchorFrame0, reason: str) -> None:
        self._held = frame
        self._held_reason = reason

    def _count(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _alone(self, frame: AnchorFrame0) -> str:
        """The first check that fails on the frame alone, or ''."""
        limit = self.checks.max_range_m
        for b in frame.blocks:
            if b.id == INVALID_ID:
                continue
            if max(b.dis_m) > limit:
                return "range"
            if b.role != _TAG:
                return "block"
        return ""

    def _against(self, ref: AnchorFrame0, frame: AnchorFrame0) -> str:
        """The first check that fails on ``frame`` after ``ref``, or ''."""
        if frame.node_id != ref.node_id or frame.node_role != ref.node_role:
            return "node"
        c = self.checks
        dt_ms = (frame.local_time_ms - ref.local_time_ms) % _WRAP
        gap = max(c.max_gap_ms, c.max_gap_periods * self._step_ms)
        if dt_ms >= _HALF or (self._step_ms and dt_ms > gap):
            return "local_time"
        return self._blocks(ref, frame, dt_ms)

    def _blocks(self, ref: AnchorFrame0, frame: AnchorFrame0, dt_ms: int) -> str:
        """Block ids and jumps (skipped when ``dt_ms`` is 0) of ``frame`` after ``ref``, or ''."""
        c = self.checks
        bound = c.max_step_m + c.max_speed_mps * dt_ms / 1000.0
        jump = ""
        for a, b in zip(ref.blocks, frame.blocks, strict=True):
            if a.id == INVALID_ID or b.id == INVALID_ID:
                continue
            if a.id != b.id:
                return "block"
            if jump or not dt_ms:
                continue
            for d0, d1 in zip(a.dis_m, b.dis_m, strict=True):
                if d0 and d1 and abs(d1 - d0) > bound:
                    jump = "jump"
            for p0, p1 in zip(a.pos_m, b.pos_m, strict=True):
                if abs(p1 - p0) > bound:
                    jump = "jump"
        return jump
