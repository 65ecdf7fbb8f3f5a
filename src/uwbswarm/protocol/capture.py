"""Capture files: raw binary serial dumps and the Zhang 2025 dataset's hex ``.mat`` form.

The dataset stores a serial read as a MATLAB char array of N rows and 2 columns, one row per byte, two
upper-case hex digits (``dec2hex(bytes, 2)``), in a variable such as ``data_hex_orgin_ch2`` or ``data_hex``.
scipy.io.loadmat returns it as an (N,) array of ``'<U2'`` strings (or (N, 2) ``'<U1'`` with
``chars_as_strings=False``). :func:`hex_chars_to_bytes` and :func:`bytes_to_hex_chars` convert both ways,
vectorised through the code points (the per-row ``bytes.fromhex`` route is about 20x slower).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import DatasetError, FrameError

__all__ = [
    "MIN_FRAME_SHARE",
    "bytes_to_hex_chars",
    "check_frame_share",
    "find_hex_variable",
    "hex_chars_to_bytes",
    "read_capture",
]

#: Files that are not captures, by their first bytes (and what reads them instead).
_NOT_CAPTURES = (
    (b"#ROSBAG", "a ROS 1 bag", "replay:BAG and solve --ranges BAG read it"),
    (b"SQLite format 3\x00", "SQLite storage (a ROS 2 bag's?)", "give the bag's folder"),
    (b"\x89MCAP", "MCAP storage (a ROS 2 bag's?)", "give the bag's folder"),
    (b"PAR1", "a Parquet table", "solve --ranges TABLE reads ranges"),
)
#: A capture is frames back to back, with a few bytes lost where a stream started or broke. Below this
#: share of its bytes in whole frames (judged from :data:`MIN_JUDGED_BYTES` bytes on) it is not one: a file
#: of another kind, or a serial stream read at the wrong baud rate, where the odd chance frame (a 1-byte
#: header, a length and an 8-bit sum pass about once in 1e5 bytes) would give phantom tags and ranges.
MIN_FRAME_SHARE = 0.01
MIN_JUDGED_BYTES = 4096


def check_frame_share(name: str, n_bytes: int, frame_bytes: int, n_frames: int) -> None:
    """Raise FrameError when whole frames are under :data:`MIN_FRAME_SHARE` of a capture's bytes."""
    if n_bytes >= MIN_JUDGED_BYTES and frame_bytes < MIN_FRAME_SHARE * n_bytes:
        share = 100 * frame_bytes / n_bytes
        raise FrameError(
            f"{name}: not a capture of NLink frames: {n_frames} frames make {share:.2g} % of its {n_bytes} "
            "bytes (another kind of file, or a stream read at the wrong baud rate)"
        )


# Code point -> nibble value; 255 marks a character that is not a hex digit.
_NIBBLE = np.full(128, 255, dtype=np.uint8)
for _i, _c in enumerate("0123456789ABCDEF"):
    _NIBBLE[ord(_c)] = _i
    _NIBBLE[ord(_c.lower())] = _i
_HEX_UPPER = np.array([ord(c) for c in "0123456789ABCDEF"], dtype=np.uint32)


def hex_chars_to_bytes(arr: npt.ArrayLike, source: str = "array") -> bytes:
    """Convert a MATLAB-style hex char array (one byte per row) to bytes.

    Parameters
    ----------
    arr : (N,) array of 2-character strings, or (N, 2) array of characters
        As scipy.io.loadmat returns a char N x 2 variable; upper or lower case hex digits.
    source : str
        Named in error messages (for example ``"file.mat: variable 'data_hex'"``).

    Returns
    -------
    bytes
        N bytes.

    Raises
    ------
    FrameError
        When the shape is wrong or a row is not two hex digits (the message names the row and its text).
    """
    a = np.asarray(arr)
    if a.dtype.kind == "S":
        a = a.astype(str)
    if a.dtype.kind != "U":
        raise FrameError(f"{source}: hex array has dtype {a.dtype}; expected characters (MATLAB char)")
    if a.ndim == 1 and a.size == 0:
        return b""
    if a.ndim == 1:
        if a.dtype.itemsize != 8:  # '<U2' is 2 code points of 4 bytes
            raise FrameError(f"{source}: hex rows have dtype {a.dtype}; expected 2-character strings ('<U2')")
        codes = np.ascontiguousarray(a).view(np.uint32).reshape(-1, 2)
    elif a.ndim == 2 and a.shape[1] == 2 and a.dtype.itemsize == 4:
        codes = np.ascontiguousarray(a).view(np.uint32).reshape(-1, 2)
    else:
        raise FrameError(
            f"{source}: hex array has shape {a.shape} dtype {a.dtype}; expected (N,) '<U2' or (N, 2)"
        )
    # Fast path for well-formed input (the 1,120 static captures are 81,920 rows each): the code points as
    # ASCII through bytes.fromhex, which runs in C and validates the digits; the length check catches the
    # whitespace fromhex would skip. Anything else takes the table path below, which names the bad row.
    if codes.size and int(codes.max()) < 128:
        try:
            fast = bytes.fromhex(codes.astype(np.uint8).tobytes().decode("ascii"))
        except ValueError:
            fast = b""
        if len(fast) == codes.shape[0]:
            return fast
    nib = _NIBBLE[np.minimum(codes, 127)]
    bad = np.flatnonzero((nib == 255).any(axis=1) | (codes >= 128).any(axis=1))
    if bad.size:
        row = int(bad[0])
        text = "".join(chr(int(c)) for c in codes[row] if c)
        raise FrameError(f"{source}: row {row + 1} is {text!r}; expected two hex digits such as '55'")
    return ((nib[:, 0] << 4) | nib[:, 1]).astype(np.uint8).tobytes()


def bytes_to_hex_chars(data: bytes | bytearray | memoryview) -> npt.NDArray[np.str_]:
    """The inverse of :func:`hex_chars_to_bytes`: an (N,) ``'<U2'`` array of upper-case hex digits.

    scipy.io.savemat writes such an array as a MATLAB char N x 2, exactly as the dataset files hold it.
    """
    b = np.frombuffer(bytes(data), dtype=np.uint8)
    codes = np.empty((b.size, 2), dtype=np.uint32)
    codes[:, 0] = _HEX_UPPER[b >> 4]
    codes[:, 1] = _HEX_UPPER[b & 0x0F]
    out: npt.NDArray[np.str_] = codes.reshape(-1).view("<U2")
    return out


def find_hex_variable(names_dtypes: dict[str, npt.NDArray[np.generic]], path: str | Path) -> str:
    """Pick the hex char variable of a loaded .mat (a name starting ``data_hex``, else the only char one)."""
    chars = [
        k for k, v in names_dtypes.items() if not k.startswith("__") and np.asarray(v).dtype.kind in "US"
    ]
    preferred = [k for k in chars if k.lower().startswith("data_hex")]
    if len(preferred) == 1:
        return preferred[0]
    if len(chars) == 1:
        return chars[0]
    found = ", ".join(f"{k!r}" for k in names_dtypes if not k.startswith("__")) or "none"
    raise DatasetError(
        f"{path}: cannot tell which variable holds the hex capture (variables: {found}); pass variable="
    )


def read_capture(path: str | Path, variable: str | None = None) -> bytes:
    """Read a capture file into raw bytes.

    Parameters
    ----------
    path : str or Path
        A ``.mat`` file (MATLAB v5, as in the Zhang dataset) holding a hex char N x 2 variable, or any other
        file, read as raw binary (``.bin`` captures from ``uwbswarm record``).
    variable : str, optional
        The .mat variable; by default the one whose name starts with ``data_hex`` or the only char variable.

    Raises
    ------
    DatasetError
        Missing or unreadable file, missing variable, or a variable that is not hex text; the message names
        the path and the variable.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such capture file")
    if path.suffix.lower() in (".csv", ".tsv", ".ndjson"):
        raise DatasetError(
            f"{path}: a table, not a capture of NLink frames (solve --ranges TABLE reads ranges)"
        )
    if path.suffix.lower() != ".mat":
        try:
            data = path.read_bytes()
        except OSError as err:
            raise DatasetError(f"{path}: cannot read capture: {err}") from err
        for magic, what, instead in _NOT_CAPTURES:
            if data.startswith(magic):
                raise DatasetError(f"{path}: {what}, not a capture of NLink frames ({instead})")
        return data
    import scipy.io

    try:
        # chars_as_strings=False keeps the (N, 2) char array as it is (half the time of joining rows).
        mat = scipy.io.loadmat(path, chars_as_strings=False)
    except (
        OSError,
        ValueError,
        NotImplementedError,
        TypeError,
        IndexError,
        scipy.io.matlab.MatReadError,
    ) as err:
        raise DatasetError(f"{path}: cannot read as a MATLAB v5 .mat file: {err}") from err
    name = variable if variable is not None else find_hex_variable(mat, path)
    if name not in mat:
        found = ", ".join(repr(k) for k in mat if not k.startswith("__")) or "none"
        raise DatasetError(f"{path}: no variable {name!r} (variables: {found})")
    try:
        return hex_chars_to_bytes(mat[name], source=f"{path}: variable {name!r}")
    except FrameError as err:
        raise DatasetError(str(err)) from err
