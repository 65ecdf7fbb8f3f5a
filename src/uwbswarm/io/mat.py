"""MATLAB MAT-file variables with MATLAB's own shapes: v5 (scipy.io) and v7.3 (HDF5, h5py).

Every variable comes back as a NumPy array whose shape is the shape MATLAB's ``size`` reports
(at least two dimensions; an ``r×c`` char array is ``(r, c)`` of dtype ``<U1``), whatever the file version:

===========  ==============================================  =================================================
version      how it is read                                  what needs care
===========  ==============================================  =================================================
v5 / v7      :func:`scipy.io.loadmat` with                   scipy joins char rows into strings unless asked
             ``chars_as_strings=False``                      not to; it already returns MATLAB's shape
v7.3         :mod:`h5py`: one dataset per variable, with     HDF5 stores the column-major array with its
             attribute ``MATLAB_class``                      dimensions reversed, so each array is transposed;
                                                             chars are uint16 code units; empty arrays store
                                                             their size instead of data (``MATLAB_empty``)
===========  ==============================================  =================================================

The writers produce files MATLAB reads: :func:`save_mat` writes v5 (compressed, as MATLAB's default ``-v7``
does) and :func:`save_mat_v73` writes the HDF5 layout of ``save -v7.3`` (512-byte MATLAB header as the HDF5
user block, transposed datasets, ``MATLAB_class`` attributes).
"""

from __future__ import annotations

import struct
import time
import zlib
from collections.abc import Iterable, Mapping
from pathlib import Path

import h5py
import numpy as np
import numpy.typing as npt
import scipy.io

from uwbswarm.errors import DatasetError

__all__ = [
    "char_rows",
    "corrupted_mat_error",
    "is_v73",
    "load_mat",
    "load_variable",
    "matlab_class",
    "save_mat",
    "save_mat_v73",
]

#: NumPy dtype -> MATLAB class name, for messages and for the v7.3 writer.
_MATLAB_CLASS: dict[np.dtype[np.generic], str] = {
    np.dtype(np.float64): "double",
    np.dtype(np.float32): "single",
    np.dtype(np.uint8): "uint8",
    np.dtype(np.uint16): "uint16",
    np.dtype(np.uint32): "uint32",
    np.dtype(np.uint64): "uint64",
    np.dtype(np.int8): "int8",
    np.dtype(np.int16): "int16",
    np.dtype(np.int32): "int32",
    np.dtype(np.int64): "int64",
    np.dtype(np.bool_): "logical",
}
_NUMPY_DTYPE: dict[str, np.dtype[np.generic]] = {name: dtype for dtype, name in _MATLAB_CLASS.items()}

_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_SKIPPED_H5 = ("#refs#", "#subsystem#")


def matlab_class(array: npt.NDArray[np.generic]) -> str:
    """MATLAB class name of an array as this module returns it (``'char'`` for ``<U1``)."""
    if array.dtype.kind == "U":
        return "char"
    return _MATLAB_CLASS.get(array.dtype, str(array.dtype))


def is_v73(path: str | Path) -> bool:
    """True when the file is a MATLAB v7.3 (HDF5) MAT-file.

    MATLAB writes the HDF5 file with a 512-byte user block holding its text header, so the HDF5 signature sits
    at offset 512; plain HDF5 files have it at 0.
    """
    with open(path, "rb") as fh:
        head = fh.read(520)
    return head.startswith(b"MATLAB 7.3") or head[512:520] == _HDF5_SIGNATURE or head[:8] == _HDF5_SIGNATURE


def load_mat(path: str | Path, names: Iterable[str] | None = None) -> dict[str, npt.NDArray[np.generic]]:
    """Read the variables of a MAT-file (v5 or v7.3), each with MATLAB's shape.

    Parameters
    ----------
    path : path-like
    names : iterable of str, optional
        Read only these variables (absent names are simply not returned).

    Returns
    -------
    dict of str to ndarray
        Numeric arrays keep their class (uint16 stays uint16); char arrays are ``<U1`` arrays of MATLAB's
        shape, e.g. ``(896, 2)`` for 896 rows of two hex digits.

    Raises
    ------
    DatasetError
        The file is missing or cannot be parsed as a MAT-file.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    wanted = None if names is None else list(names)
    try:
        if is_v73(path):
            return _load_v73(path, wanted)
        raw = scipy.io.loadmat(path, chars_as_strings=False, variable_names=wanted)
    except DatasetError:
        raise
    except zlib.error as err:
        raise corrupted_mat_error(path, err) from err
    except (OSError, ValueError, TypeError, KeyError, NotImplementedError, EOFError) as err:
        where = None if is_v73(path) else _corrupt_variable(path)
        if where is not None:  # a compressed variable cut short or followed by junk: name it
            raise DatasetError(f"{path}: {where} is corrupted: {err}") from err
        raise DatasetError(f"{path}: cannot read MAT-file: {err}") from err
    return {k: np.asarray(v) for k, v in raw.items() if not k.startswith("__")}


def corrupted_mat_error(path: str | Path, err: zlib.error) -> DatasetError:
    """The one-line error for a v5 MAT-file whose compressed data does not inflate: file, variable, cause."""
    p = Path(path)
    return DatasetError(f"{p}: {_corrupt_variable(p) or 'a compressed variable'} is corrupted: {err}")


#: MAT v5 data types of the element walk in :func:`_corrupt_variable`.
_MI_INT8, _MI_MATRIX, _MI_COMPRESSED = 1, 14, 15


def _corrupt_variable(path: Path) -> str | None:
    """Name the first variable of a v5 MAT-file whose compressed data does not inflate to its end exactly
    (for the message; None when every compressed variable does).

    The file is a 128-byte header then elements ``(type uint32, size uint32, data)``; a compressed variable
    is a zlib stream holding a ``miMATRIX`` whose third sub-element is the name. The name is read from the
    start of the stream even when its end is corrupted; when even that fails the variable is named by its
    position.
    """
    try:
        data = path.read_bytes()
    except OSError:
        return None
    order = ">" if data[126:128] == b"MI" else "<"
    offset, index = 128, 0
    while offset + 8 <= len(data):
        kind, size = struct.unpack_from(f"{order}II", data, offset)
        body = data[offset + 8 : offset + 8 + size]
        if kind == _MI_COMPRESSED and not _inflates(body):
            name = _matrix_name(_inflate_head(body), order)
            where = f"element {index + 1} at byte {offset}"
            return f"variable {name!r} ({where})" if name else f"the variable of {where} (name unreadable)"
        offset += 8 + size + (-size % 8 if kind != _MI_COMPRESSED else 0)
        index += 1
    return None


def _inflates(body: bytes) -> bool:
    """True when ``body`` is one whole zlib stream: it checks, and ends where the element ends."""
    inflater = zlib.decompressobj()
    try:
        inflater.decompress(body)
    except zlib.error:
        return False
    return inflater.eof and not inflater.unused_data


def _inflate_head(body: bytes) -> bytes:
    """As many of the first 4096 inflated bytes of a zlib stream as come out before it breaks."""
    out = b""
    inflater = zlib.decompressobj()
    for start in range(0, min(len(body), 4096), 16):  # a few bytes at a time: keep what precedes the damage
        try:
            out += inflater.decompress(body[start : start + 16])
        except zlib.error:
            break
    return out


def _matrix_name(head: bytes, order: str) -> str | None:
    """The array name of a ``miMATRIX`` element from the first bytes of its data, or None."""
    try:
        kind, _ = struct.unpack_from(f"{order}II", head, 0)
        if kind != _MI_MATRIX:
            return None
        pos = 8
        for _ in range(2):  # array flags, dimensions
            _, size = struct.unpack_from(f"{order}II", head, pos)
            pos += 8 + size + (-size % 8)
        first, second = struct.unpack_from(f"{order}II", head, pos)
        if first >> 16:  # the small element format: size in the upper 16 bits, data in the next 4 bytes
            raw = head[pos + 4 : pos + 4 + (first >> 16)]
        elif first == _MI_INT8:
            raw = head[pos + 8 : pos + 8 + second]
        else:
            return None
        return raw.decode("ascii") or None
    except (struct.error, UnicodeDecodeError):
        return None


def load_variable(path: str | Path, name: str) -> npt.NDArray[np.generic]:
    """One variable of a MAT-file (v5 or v7.3) with MATLAB's shape; DatasetError lists what the file holds."""
    found = load_mat(path)
    if name not in found:
        raise DatasetError(f"{path}: no variable {name!r}; found {sorted(found)}")
    return found[name]


def _load_v73(path: Path, wanted: list[str] | None) -> dict[str, npt.NDArray[np.generic]]:
    out: dict[str, npt.NDArray[np.generic]] = {}
    with h5py.File(path, "r") as f:
        for name in f:
            if name in _SKIPPED_H5 or (wanted is not None and name not in wanted):
                continue
            node = f[name]
            if not isinstance(node, h5py.Dataset):
                raise DatasetError(
                    f"{path}: variable {name!r} is a struct or cell; only plain arrays are read"
                )
            out[name] = _h5_array(path, name, node)
    return out


def _h5_array(path: Path, name: str, ds: h5py.Dataset) -> npt.NDArray[np.generic]:
    cls = ds.attrs.get("MATLAB_class", b"double")
    cls = cls.decode() if isinstance(cls, bytes) else str(cls)
    if int(np.asarray(ds.attrs.get("MATLAB_empty", 0))):
        # An empty variable stores its MATLAB size vector as the data.
        size = tuple(int(s) for s in np.asarray(ds[()]).ravel())
        dtype = np.dtype("<U1") if cls == "char" else _NUMPY_DTYPE.get(cls, np.dtype(np.float64))
        return np.zeros(size, dtype=dtype)
    data = np.asarray(ds[()])
    # HDF5 holds the column-major MATLAB array with reversed dimensions: transposing restores MATLAB's shape.
    data = np.ascontiguousarray(data.T)
    if data.ndim < 2:
        data = data.reshape(data.shape + (1,) * (2 - data.ndim))
    if cls == "char":
        return data.astype(np.uint32).view("<U1")
    if cls == "logical":
        return data.astype(np.bool_)
    if cls not in _NUMPY_DTYPE:
        raise DatasetError(
            f"{path}: variable {name!r} has MATLAB class {cls!r}; only numeric and char are read"
        )
    return data.astype(_NUMPY_DTYPE[cls], copy=False)


def char_rows(array: npt.NDArray[np.generic]) -> npt.NDArray[np.str_]:
    """A MATLAB char array ``(r, c)`` of ``<U1`` as the ``(r,)`` array of ``<Uc`` strings savemat wants."""
    a = np.ascontiguousarray(array, dtype="<U1")
    if a.ndim != 2:
        raise DatasetError(f"char array has shape {a.shape}; expected (rows, columns)")
    return a.view(f"<U{a.shape[1]}").reshape(a.shape[0])


def save_mat(path: str | Path, variables: Mapping[str, npt.NDArray[np.generic]]) -> Path:
    """Write variables to a compressed v5 MAT-file (what MATLAB's default ``save`` produces).

    Numeric arrays are written with their dtype and shape (``(8, 7)`` uint16 becomes MATLAB uint16 8×7);
    ``<U1`` arrays of shape ``(r, c)`` become MATLAB char r×c.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    prepared: dict[str, npt.NDArray[np.generic]] = {}
    for name, value in variables.items():
        arr = np.asarray(value)
        # savemat writes an (r,) array of c-character strings as char r×c; a 2-D '<U1' array is joined first.
        prepared[name] = char_rows(arr) if arr.dtype.kind == "U" and arr.ndim == 2 else arr
    scipy.io.savemat(path, prepared, format="5", do_compression=True, oned_as="column")
    return path


def save_mat_v73(path: str | Path, variables: Mapping[str, npt.NDArray[np.generic]]) -> Path:
    """Write variables the way MATLAB's ``save -v7.3`` does (HDF5 with a MATLAB header user block).

    Each variable becomes a dataset holding the transposed array (so HDF5's row-major reversed dimensions are
    MATLAB's column-major ones) with a ``MATLAB_class`` attribute; chars are stored as uint16 code units with
    ``MATLAB_int_decode = 2``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w", userblock_size=512, libver="earliest") as f:
        for name, value in variables.items():
            arr = np.asarray(value)
            if arr.ndim < 2:
                arr = arr.reshape(arr.shape + (1,) * (2 - arr.ndim))
            cls = matlab_class(arr)
            if cls == "char":
                data = np.ascontiguousarray(arr, dtype="<U1").view(np.uint32).astype(np.uint16)
            elif cls == "logical":
                data = arr.astype(np.uint8)
            elif arr.dtype in _MATLAB_CLASS:
                data = arr
            else:
                raise DatasetError(
                    f"{path}: cannot store variable {name!r} of dtype {arr.dtype} in a MAT-file"
                )
            ds = f.create_dataset(name, data=np.ascontiguousarray(data.T))
            ds.attrs["MATLAB_class"] = np.bytes_(cls)
            if cls == "char":
                ds.attrs["MATLAB_int_decode"] = np.int32(2)
    stamp = time.strftime("%a %b %d %H:%M:%S %Y", time.gmtime())
    text = f"MATLAB 7.3 MAT-file, Platform: uwbswarm, Created on: {stamp} HDF5 schema 1.00 .".encode()
    # 116 bytes of text, 8 bytes of subsystem offset, version 0x0200 and the endian indicator 'IM'.
    header = text.ljust(116, b" ")[:116] + b"\x00" * 8 + b"\x00\x02" + b"IM"
    with open(path, "r+b") as fh:
        fh.write(header.ljust(512, b"\x00"))
    return path
