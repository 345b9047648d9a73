"""The package's file layer: atomic and durable writes, the checked ``.npz`` reader, figures and CSV.

Every file the package writes goes through :func:`atomic_write`: the bytes go
to a temporary file beside the final name (``tmpXXXXXXXX<ext>.tmp``, the
pattern :data:`TEMPORARY_GLOB`), which is then renamed over it, so a reader
never sees half a file and an interrupted run leaves at most a temporary file
that :func:`remove_leftovers` recognises. ``durable=True`` also flushes the
bytes to the disk before the rename and the directory after it (the job
files of a run). Every ``.npz`` holds its JSON metadata as the array
``__meta__`` and is read back by :func:`load_npz`, which checks each header
before reading anything and never unpickles.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import math
import os
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ._validation import StrPath, check_domain_config, check_memory, format_bytes

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Longest JSON metadata (characters) a file may hold.
MAX_META_CHARS = 10_000_000
#: Deepest nesting of lists and objects in a file's JSON metadata.
MAX_META_DEPTH = 64
#: The names of :func:`atomic_write`'s temporary files (a glob pattern).
TEMPORARY_GLOB = "tmp*.tmp"


def atomic_savez(path: StrPath, meta: dict[str, Any], arrays: Mapping[str, ArrayLike], *,
                 durable: bool = False) -> None:
    """Save ``arrays`` and the JSON ``meta`` into one ``.npz``, atomically.

    The JSON is stored as the array ``__meta__`` (a unicode scalar), so the file
    never needs pickle to read. ``durable``: as :func:`atomic_write`'s.
    """
    path = os.fspath(path)
    if not path.endswith(".npz"):
        raise ValueError(f"path must end with .npz, got {path!r}")
    payload: dict[str, Any] = {"__meta__": np.array(json.dumps(meta))}  # Any: else mypy matches it to allow_pickle
    for name, array in arrays.items():
        if name == "__meta__":
            raise ValueError("'__meta__' is reserved")
        payload[name] = np.asarray(array)
    atomic_write(path, lambda handle: np.savez(handle, **payload), binary=True, durable=durable)


def atomic_write_text(path: StrPath, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file in the same
    directory and a rename, creating the directory if needed."""
    atomic_write(path, lambda handle: handle.write(text), binary=False)


def atomic_write(path: StrPath, write: Callable[[IO[Any]], object], binary: bool = True, *,
                 durable: bool = False) -> None:
    """Call ``write(handle)`` on a temporary file beside ``path``, then rename
    it to ``path``; on any error the temporary file is removed.

    Parameters
    ----------
    path : str or path
        The final name; its directory is created if needed.
    write : callable(handle)
        Writes the whole content into the open temporary file.
    binary : bool, default True
        A binary handle, else a UTF-8 text handle.
    durable : bool, default False
        Also flush the content to the disk (``fsync``) before the rename and
        the directory after it, so that the file survives a crash of the
        machine, not only of the process.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, suffix=os.path.splitext(path)[1] + ".tmp")
    try:
        with (os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8")) as handle:
            write(handle)
            if durable:
                handle.flush()
                os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    if durable:
        _fsync_directory(directory)


def _fsync_directory(directory: str) -> None:
    if os.name != "posix":
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError:  # a file system that cannot sync a directory: the rename is still atomic
        pass
    finally:
        os.close(fd)


def _umask() -> int:
    """The process umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def remove_leftovers(*directories: StrPath) -> None:
    """Remove the temporary files (:data:`TEMPORARY_GLOB`) that writes killed mid-way left in ``directories``.

    Only the process that holds a directory's lock may call it: another
    writer's temporary file is work in progress.
    """
    for directory in directories:
        for leftover in Path(directory).glob(TEMPORARY_GLOB):
            leftover.unlink(missing_ok=True)


def save_figure(figure: Figure, path: StrPath, dpi: float = 110) -> None:
    """Write a matplotlib figure to ``path`` as a PNG, atomically (:func:`atomic_write`)."""
    atomic_write(path, lambda handle: figure.savefig(handle, format="png", dpi=dpi, bbox_inches="tight"))


def csv_cell(value: Any) -> str:
    """How a value is written into a CSV cell: empty for None, ``repr`` for a float (all its digits; ``nan``)."""
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def format_value(value: Any, spec: str = ".2f", missing: str = "n/a") -> str:
    """How a number is written into a Markdown table: ``format(value, spec)``, or ``missing`` for None and NaN."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return missing
    return format(value, spec)


def plural(count: int, noun: str, many: str | None = None) -> str:
    """``"1 trial"``, ``"3 trials"``: a count with its noun in the right number (``many``: an irregular plural)."""
    return f"{count} {noun if count == 1 else (many or noun + 's')}"


def csv_text(columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> str:
    """The text of a CSV file: a header of ``columns``, then a line per row (missing keys empty; :func:`csv_cell`)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([csv_cell(row.get(column)) for column in columns])
    return buffer.getvalue()


def write_csv(path: StrPath, columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> None:
    """Write :func:`csv_text` of ``rows`` to ``path``, atomically."""
    atomic_write_text(path, csv_text(columns, rows))


def write_error(error: OSError, what: str, hint: str = "") -> OSError:
    """An ``OSError`` (same ``errno``) of one line: ``what``, the reason ("disk full"
    for a full disk or quota) and ``hint``."""
    reason = error.strerror or str(error) or type(error).__name__
    if error.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
        reason = f"disk full ({reason})"
    message = f"{what}: {reason}" + (f"; {hint}" if hint else "")
    new = OSError(message)
    new.errno = error.errno
    return new


def is_damaged(path: StrPath) -> bool:
    """Whether the ``.npz`` at ``path`` fails the zip archive's own checks (truncated, or bytes
    changed: a bad central directory or a member's CRC-32), as against an intact
    file of another kind, version or size, which :func:`load_npz` refuses.
    Reads the members in chunks (``testzip``): never what a header claims."""
    try:
        with zipfile.ZipFile(path) as archive:
            return archive.testzip() is not None
    except (OSError, EOFError, ValueError, RuntimeError, NotImplementedError, zipfile.BadZipFile, zlib.error):
        return True


def move_aside(path: StrPath, suffix: str = ".corrupt") -> Path:
    """Rename ``path`` to ``path + suffix`` (or ``.2``, ``.3``... after it, the first name free); the new path."""
    path = Path(path)
    aside = candidate = path.with_name(path.name + suffix)
    number = 1
    while candidate.exists():
        number += 1
        candidate = aside.with_name(f"{aside.name}.{number}")
    os.replace(path, candidate)
    return candidate


def load_npz(path: StrPath, expected_format: str,
             expected_version: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read an ``.npz`` written by :func:`atomic_savez` and check its format.

    Every member's ``.npy`` header is read and checked before any array is:
    a member must be an array (never pickle: no object dtype), of a shape
    whose bytes the member holds and the machine's memory can take; the JSON
    metadata is at most :data:`MAX_META_CHARS` characters and
    :data:`MAX_META_DEPTH` levels deep, and a domain description in it may
    not claim an absurd size (:func:`~mtfactors._validation.check_domain_config`).

    Returns ``(meta, arrays)``. Raises ``ValueError`` with the path for a
    missing, corrupt, foreign, newer or oversized file; never unpickles and
    never allocates what a header claims before checking it.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"{path}: no such file")
    try:
        with zipfile.ZipFile(path) as archive:
            arrays = _read_arrays(path, archive)
    except _Refused as error:
        raise ValueError(str(error)) from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error, NotImplementedError,
            RuntimeError) as error:  # RuntimeError: an encrypted member; NotImplementedError: unknown compression
        raise ValueError(f"{path}: not a readable .npz file ({error})") from error
    if "__meta__" not in arrays:
        raise ValueError(f"{path}: not an mtfactors file (no metadata); expected {expected_format}")
    meta = _parse_meta(path, arrays.pop("__meta__"))
    if not isinstance(meta, dict) or meta.get("format") != expected_format:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise ValueError(f"{path}: expected a {expected_format} file, got {found!r}")
    version = meta.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1 or version > expected_version:
        raise ValueError(
            f"{path}: unsupported {expected_format} version {version!r} (this mtfactors reads up to {expected_version})"
        )
    check_domain_config(meta.get("domain"), f"{path}: domain")
    return meta, arrays


class _Refused(ValueError):
    """A refusal of :func:`load_npz` whose message is final (it names the file)."""


def _read_arrays(path: str, archive: zipfile.ZipFile) -> dict[str, np.ndarray]:
    """Check every member's header, then read the arrays (as ``numpy.load`` does)."""
    members = []
    total = 0
    seen = set()
    for info in archive.infolist():
        name = info.filename
        if not name.endswith(".npy"):
            raise _Refused(f"{path}: not a readable .npz file: member {name!r} is not a .npy array")
        if name in seen:
            raise _Refused(f"{path}: not a readable .npz file: member {name!r} appears twice")
        seen.add(name)
        with archive.open(info) as handle:
            dtype, shape = _read_header(path, name, handle)
            header_size = handle.tell()
        count = math.prod(shape)
        n_bytes = count * dtype.itemsize
        held = info.file_size - header_size
        if info.compress_type == zipfile.ZIP_STORED:
            held = min(held, info.compress_size - header_size)
        if n_bytes > held:
            raise _Refused(
                f"{path}: not a readable .npz file: {name} claims shape {shape} of {dtype} "
                f"({format_bytes(n_bytes)}) but holds only {max(held, 0)} bytes of data"
            )
        if dtype.itemsize == 0 and count > 0:
            raise _Refused(f"{path}: not a readable .npz file: {name} has dtype {dtype} of size 0 with shape {shape}")
        if name == "__meta__.npy" and n_bytes > 4 * MAX_META_CHARS:
            raise _Refused(f"{path}: metadata too large: {format_bytes(n_bytes)}, more than the limit of "
                           f"{MAX_META_CHARS} characters")
        total += count * max(dtype.itemsize, 8)  # as read, and as float64 / int64 once validated
        members.append((name[:-4], info))
    try:
        check_memory(total, f"{path}: the arrays of the file", "this is not a file to load on this machine")
    except ValueError as error:
        raise _Refused(str(error)) from None
    arrays = {}
    for key, info in members:
        with archive.open(info) as handle:
            arrays[key] = np.lib.format.read_array(handle, allow_pickle=False)
    return arrays


def _read_header(path: str, name: str, handle: IO[bytes]) -> tuple[np.dtype, tuple[int, ...]]:
    """The dtype and shape of a ``.npy`` member, read from its header alone."""
    try:
        version = np.lib.format.read_magic(handle)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(handle)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(handle)
        else:
            raise ValueError(f"unsupported .npy format version {version}")
    except (ValueError, EOFError, SyntaxError, RecursionError, MemoryError, OverflowError) as error:
        raise _Refused(f"{path}: not a readable .npz file: {name} has a malformed .npy header ({error})") from None
    if dtype.hasobject:
        raise _Refused(f"{path}: not a readable .npz file: {name} has dtype object, which only pickle could read "
                       "(refused)")
    if any(size < 0 for size in shape):
        raise _Refused(f"{path}: not a readable .npz file: {name} has a negative shape {shape}")
    return dtype, tuple(int(size) for size in shape)


def _parse_meta(path: str, array: np.ndarray) -> Any:
    """The JSON of a file's ``__meta__`` array, refusing an oversized or deeply nested one."""
    if array.dtype.kind != "U" or array.shape != ():
        raise ValueError(f"{path}: corrupt metadata (expected a JSON string, got an array of dtype {array.dtype} "
                         f"and shape {array.shape})")
    text = str(array)
    if len(text) > MAX_META_CHARS:
        raise ValueError(f"{path}: metadata too large: {len(text)} characters, more than the limit of "
                         f"{MAX_META_CHARS}")
    try:
        meta = json.loads(text)
    except RecursionError:
        raise ValueError(f"{path}: corrupt metadata (JSON nested too deeply; the limit is {MAX_META_DEPTH} "
                         "levels)") from None
    except ValueError as error:  # JSONDecodeError, and integers of more digits than Python converts
        raise ValueError(f"{path}: corrupt metadata ({error})") from error
    if _json_depth(meta) > MAX_META_DEPTH:
        raise ValueError(f"{path}: corrupt metadata (JSON nested more than {MAX_META_DEPTH} levels deep)")
    return meta


def _json_depth(value: Any) -> int:
    """Deepest nesting of lists and dicts in parsed JSON (without recursion)."""
    deepest = 0
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else None
        if children is None:
            continue
        deepest = max(deepest, depth)
        if depth <= MAX_META_DEPTH:  # deeper than the limit is enough to know
            stack.extend((child, depth + 1) for child in children)
    return deepest

