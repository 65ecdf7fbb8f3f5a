"""``uwbswarm emulate``: an emulated LinkTrack on a pseudo-terminal.

Prints the pseudo-terminal's path on stdout (one line, flushed at once, so a script can read it), then
streams frames while a reader has the port open, until Ctrl-C, ``--duration`` or ``--count``. The frames
come from the built-in moving scene (``--frame anchor|node2|node3``, ``--tags``, ``--seed``) or from a
capture (``--replay``). A short report goes to stderr at the end.

The built-in scene's anchors are the eight of the Zhang et al. 2025 outdoor box; the command prints them on
stderr at the start (as ``anchor_id`` 1..8 for A0..A7, the numbering of the range tables), writes them with
``--anchors-out anchors.csv``, and an ANCHOR_FRAME0 stream carries them in a SETTING_FRAME0 once a second,
which ``uwbswarm live`` reads when it has no ``--anchors`` table.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from uwbswarm.device.emulator import DEFAULT_RATE_HZ, Emulator
from uwbswarm.device.scene import MAX_TAGS, ZHANG_OUTDOOR_ANCHORS_M
from uwbswarm.device.sources import FrameKind, Pacing

__all__ = ["register"]


def _run(args: argparse.Namespace) -> int:
    _check_values(args)
    if args.replay is not None:
        scene_only = [
            name
            for name, given in (
                ("--anchors-out", args.anchors_out is not None),
                ("--no-setting", args.no_setting),
            )
            if given
        ]
        if scene_only:
            from uwbswarm.errors import ConfigError

            raise ConfigError(
                f"{', '.join(scene_only)} with --replay: the options of the built-in scene, which a replay "
                f"does not use ({args.replay} holds its own frames)"
            )
        emu = Emulator.from_capture(
            args.replay,
            rate_hz=args.rate,
            pacing=args.pacing,
            loop=args.loop,
            count=args.count,
            duration_s=args.duration,
        )
    else:
        kind = FrameKind.parse(args.frame)
        announce = kind is FrameKind.ANCHOR and not args.no_setting
        emu = Emulator.from_scene(
            frame=kind,
            tags=args.tags,
            seed=args.seed,
            rate_hz=args.rate,
            noise_std_m=args.noise,
            count=args.count,
            duration_s=args.duration,
            settings_every_s=_SETTING_PERIOD_S if announce else None,
        )
        _announce_scene(args, announce, module_ids=kind is not FrameKind.ANCHOR)
    emu.start()
    try:
        print(emu.path, flush=True)
        # Wake up regularly so Ctrl-C is handled promptly on every platform.
        while not emu.wait(timeout_s=0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    if not getattr(args, "quiet", False):
        rate = emu.achieved_rate_hz()
        shown = f"{rate:.2f} Hz" if math.isfinite(rate) else "n/a"
        print(
            f"uwbswarm emulate: sent {emu.frames_count} frames, {emu.bytes_sent} bytes, rate {shown}",
            file=sys.stderr,
        )
    return 0


#: How often an ANCHOR_FRAME0 stream repeats its SETTING_FRAME0 with the anchors (s).
_SETTING_PERIOD_S = 1.0


def _announce_scene(args: argparse.Namespace, setting: bool, *, module_ids: bool = False) -> None:
    """Say which anchors the built-in scene uses (stderr), and write them with ``--anchors-out``, numbered
    as its frames name them: 1..8 for A0..A7 in ANCHOR_FRAME0, the module ids 0..7 in NODE frames (the
    project's numbering; a table numbered otherwise is refused by ``live``)."""
    anchors = np.asarray(ZHANG_OUTDOOR_ANCHORS_M, dtype=np.float64)
    first = 0 if module_ids else 1
    ids = np.arange(first, first + len(anchors), dtype=np.int64)
    if args.anchors_out is not None:
        from uwbswarm.io.tables import Anchors, write_anchors

        write_anchors(Anchors(ids, anchors), args.anchors_out)
    if getattr(args, "quiet", False):
        return
    where = "; ".join(f"{i} ({x:g}, {y:g}, {z:g})" for i, (x, y, z) in zip(ids, anchors, strict=True))
    lines = [
        f"uwbswarm emulate: built-in scene: {args.tags} tag(s) flying loops among the 8 anchors of the Zhang "
        "et al. 2025 outdoor box (18 x 12 m, 7.9 m high)",
        f"uwbswarm emulate: anchors (anchor_id {ids[0]}..{ids[-1]} = A0..A7"
        + (", their module ids" if module_ids else "")
        + f", x, y, z in m): {where}",
    ]
    if setting:
        lines.append(
            f"uwbswarm emulate: a SETTING_FRAME0 with these anchors goes out every {_SETTING_PERIOD_S:g} s "
            "(uwbswarm live reads it when given no --anchors)"
        )
    if args.anchors_out is not None:
        lines.append(f"uwbswarm emulate: anchors written to {args.anchors_out}")
    print("\n".join(lines), file=sys.stderr, flush=True)


def _check_values(args: argparse.Namespace) -> None:
    """The numbers' ranges: a value out of its range is a uwbswarm error (exit 1), one that does not parse
    a usage error (exit 2, argparse)."""
    from uwbswarm.cli.common import check_positive
    from uwbswarm.errors import ConfigError

    check_positive("--rate", args.rate, "frames/s")
    check_positive("--seed", args.seed, "", least=0)
    check_positive("--duration", args.duration, "s")
    if args.count is not None and args.count < 1:
        raise ConfigError(f"--count {args.count}; expected a frame count >= 1")
    if not 1 <= args.tags <= MAX_TAGS:
        raise ConfigError(f"--tags {args.tags}; expected 1 to {MAX_TAGS} tags")


def register(sub: Any) -> None:
    """Add the ``emulate`` subcommand."""
    parser = sub.add_parser(
        "emulate",
        help="emulate a LinkTrack on a pseudo-terminal (moving scene or replay)",
        description=(
            "Open a pseudo-terminal, print its path, and write LinkTrack frames into it at the device's rate "
            "while a reader has it open. Point 'uwbswarm record' (or any serial program) at the path."
        ),
    )
    parser.add_argument("--replay", type=Path, default=None, metavar="CAPTURE", help="replay this capture")
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, help="frames per second (default 50)")
    parser.add_argument(
        "--pacing",
        choices=[p.value for p in Pacing],
        default=Pacing.RATE.value,
        help="replay: fixed --rate, or the frames' own local_time clock",
    )
    parser.add_argument("--loop", action="store_true", help="replay: start over after the last frame")
    parser.add_argument(
        "--frame",
        choices=[k.value for k in FrameKind],
        default=FrameKind.ANCHOR.value,
        help="scene: ANCHOR_FRAME0 (all tags) or NODE_FRAME2/3 of tag 0",
    )
    parser.add_argument("--tags", type=int, default=4, help=f"scene: number of tags, 1 to {MAX_TAGS}")
    parser.add_argument("--seed", type=int, default=0, help="scene: seed of the range noise")
    parser.add_argument(
        "--noise", type=float, default=0.05, metavar="M", help="scene: range noise std, metres"
    )
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S s of stream")
    parser.add_argument("--count", type=int, default=None, metavar="N", help="stop after N frames")
    parser.add_argument(
        "--anchors-out",
        type=Path,
        default=None,
        metavar="CSV",
        help="scene: write its anchors (anchor_id 1..8, or the module ids 0..7 with --frame node2|node3; "
        "x, y, z in m) to this table for solve/live --anchors",
    )
    parser.add_argument(
        "--no-setting",
        action="store_true",
        help="scene: no SETTING_FRAME0 with the anchors (else sent once a second with --frame anchor)",
    )
    parser.set_defaults(func=_run)
