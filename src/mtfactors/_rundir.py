"""Run directories: one writer at a time, the recorded configuration, and what a killed run left.

A run directory (``mtfactors reproduce``'s and ``mtfactors learn``'s) holds
``config.json`` (:func:`provenance_record`: the configuration with the
package versions, the code revision and the machine) and the run's result
files. :func:`open_run_directory` does what every run does on opening one:

- **Refuse what is not this run.** A path that is not a directory, a
  non-empty directory without ``config.json``, and a directory of another
  configuration (:class:`OtherConfigurationError` lists the differences, :func:`config_changes`).
- **One writer.** With ``lock``, an exclusive lock on ``DIR/.lock``
  (:class:`RunLock`) until it is released: a second writer of the same
  directory refuses at once with :class:`RunLockedError` naming the holder's
  pid. The lock is ``flock`` (released by the kernel when its holder dies, so
  a killed run never blocks the next; the file, holding the pid, is removed
  on release); without ``fcntl`` (Windows) it is a file made with ``O_EXCL``
  holding the pid, taken over when that process is gone. Readers take no lock.
- **Clean up.** The lock's holder removes the temporary files of writes a
  killed run left (:func:`mtfactors._io.remove_leftovers`).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import socket
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, NamedTuple

from ._io import atomic_write_text, remove_leftovers, write_error
from ._validation import StrPath

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: the O_EXCL lock file
    fcntl = None  # type: ignore[assignment]

CONFIG_FILE = "config.json"
LOCK_FILE = ".lock"
_LOCK_TRIES = 40  # x 0.05 s: a holder between taking the lock and writing its pid
_STALE_EMPTY_LOCK_SECONDS = 10.0  # an empty O_EXCL lock file this old: its maker died before writing its pid


class RunLockedError(ValueError):
    """Another process holds the lock of a run directory (``.path``, ``.pid``)."""

    def __init__(self, path: Path, pid: int | None, host: str | None = None, kind: str = "run") -> None:
        self.path = path
        self.pid = pid
        holder = "pid unknown" if pid is None else f"pid {pid}"
        if host is not None and host != socket.gethostname():
            holder += f" on {host}"
        super().__init__(f"another {kind} ({holder}) is writing {path}; wait for it or write to another directory")


def config_digest(config: Mapping[str, Any]) -> str:
    """A short stable digest of a configuration (16 hex digits of the SHA-256 of its sorted JSON)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]


class OtherConfigurationError(ValueError):
    """A run directory holds a run of another configuration (``.path``, ``.kind``, ``.changes``: a list of
    ``(setting, there, now)`` with ``setting`` a dotted path of the configuration).

    The message names the settings as the configuration does; a command line can name them as its options
    (:meth:`message`).
    """

    def __init__(self, path: Path, kind: str, changes: list[tuple[str, Any, Any]]) -> None:
        self.path, self.kind, self.changes = path, kind, changes
        super().__init__(self.message())

    def message(self, names: Callable[[str], str] | None = None, remedy: str = "write to another directory, or "
                "use the same settings as that run") -> str:
        """The one-line refusal, each setting named by ``names(setting)`` (default: its dotted path)."""
        name = names or (lambda setting: setting)
        shown = ", ".join(f"{name(setting)}: {json.dumps(there)} there, {json.dumps(now)} now"
                          for setting, there, now in self.changes[:6])
        more = f" and {len(self.changes) - 6} more" if len(self.changes) > 6 else ""
        return f"{self.path} holds a {self.kind} with another configuration ({shown}{more}); {remedy}"


class RunDirectoryState(NamedTuple):
    """What :func:`open_run_directory` found and did."""

    lock: RunLock | None  #: the lock held (None without ``lock``)
    resumed: bool  #: whether the directory held the run already
    digests: tuple[str, ...]  #: the configuration digests whose result files belong to this run
    extended: bool  #: whether the stored configuration was extended to this one
    record: Mapping[str, Any]  #: the ``config.json`` record as it now stands


def open_run_directory(path: StrPath, config: Mapping[str, Any], *, kind: str, lock: bool,
                       subdirectories: Sequence[str] = (),
                       extends: Callable[[Mapping[str, Any], Mapping[str, Any]], bool] | None = None,
                       record: Mapping[str, Any] | None = None) -> RunDirectoryState:
    """Open (or create) the run directory ``path`` of ``config``: the steps every run takes (see the module).

    Parameters
    ----------
    path : str or path
    config : dict
        The run's configuration (plain JSON); a new directory records it in
        ``config.json``, an existing one must hold the same, or one that
        ``config`` extends.
    kind : str
        What the run is (``"reproduce run"``, ``"learn run"``): recorded, and a
        directory of another kind is refused as such.
    lock : bool
        Take the directory's lock (a writer) and remove the temporary files
        a killed run left; else only read (but create a new directory and its
        ``config.json``).
    subdirectories : sequence of str
        Made inside ``path`` (and cleaned up with it).
    extends : callable(stored, config) -> bool, optional
        Whether ``config`` extends a stored configuration that differs from it
        (more of the same work, every result file of the stored one still
        valid): then a writer records ``config`` and adds its digest to those
        of the run. Without it any difference is refused.
    record : dict, optional
        More of the run's provenance for a new ``config.json`` (e.g. the preset's name and file).

    Returns
    -------
    RunDirectoryState

    Raises
    ------
    ValueError
        ``path`` is a file, a non-empty directory of no run, a run of another
        kind; :class:`OtherConfigurationError` (a ``ValueError``) for a run
        of another configuration; :class:`RunLockedError` (a ``ValueError``)
        when another process holds the lock.
    OSError
        When ``config.json`` cannot be written (one line, naming the file).
    """
    path = Path(path)
    config_path = path / CONFIG_FILE
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path}: exists and is not a directory")
    held: RunLock | None = None
    if lock:
        _check_new_directory(path, kind)  # before the lock file goes in
        path.mkdir(parents=True, exist_ok=True)
        held = RunLock(path, kind)
        held.acquire()
    extended = False
    try:
        resumed = config_path.exists()
        if resumed:
            try:
                stored_record = json.loads(config_path.read_text(encoding="utf-8"))
                stored = stored_record["config"]
            except (OSError, ValueError, KeyError, TypeError) as error:
                raise ValueError(f"{config_path}: unreadable run configuration ({error}); write to another "
                                 "directory") from error
            stored_kind = _kind_of(stored_record)
            if stored_kind != kind:
                raise ValueError(f"{path} holds a {stored_kind}, not a {kind}; write to another directory")
            digests = tuple(stored_record.get("digests") or [config_digest(stored)])
            if stored != config:
                if not (lock and extends is not None and extends(stored, config)):
                    raise OtherConfigurationError(path, kind, config_changes(stored, config))
                digests += (config_digest(config),)
                updated = {**stored_record, "config": config, "seed": config["seed"], "digests": list(digests),
                           "extended": datetime.now(timezone.utc).isoformat(timespec="seconds")}
                _write_record(config_path, updated)
                stored_record, extended = updated, True
        else:
            _check_new_directory(path, kind)
            path.mkdir(parents=True, exist_ok=True)
            digests = (config_digest(config),)
            stored_record = {**provenance_record(config, kind), **(record or {})}
            _write_record(config_path, stored_record)
        for name in subdirectories:
            (path / name).mkdir(exist_ok=True)
        if lock:
            remove_leftovers(path, *(path / name for name in subdirectories))
    except BaseException:
        if held is not None:
            held.release()
        raise
    return RunDirectoryState(held, resumed, digests, extended, stored_record)


def _write_record(config_path: Path, record: Mapping[str, Any]) -> None:
    try:
        atomic_write_text(config_path, json.dumps(record, indent=2) + "\n")
    except OSError as error:
        raise write_error(error, f"{config_path}: could not write the run configuration") from error


def _kind_of(record: Mapping[str, Any]) -> str:
    """The kind a ``config.json`` records; for one written before kinds were recorded, the kind its
    configuration shows (a learn run's has the format ``mtfactors.online-run``)."""
    if isinstance(record.get("kind"), str):
        return str(record["kind"])
    config = record.get("config")
    return "learn run" if isinstance(config, dict) and config.get("format") == "mtfactors.online-run" else \
        "reproduce run"


def _check_new_directory(path: Path, kind: str) -> None:
    if (path / CONFIG_FILE).exists() or not path.is_dir():
        return
    if any(entry.name != LOCK_FILE for entry in path.iterdir()):
        raise ValueError(f"{path}: not empty and not a {kind} (no {CONFIG_FILE}); use a new directory")


class RunLock:
    """The exclusive lock of a run directory: ``flock`` on ``DIR/.lock``, else
    (no ``fcntl``) the ``O_EXCL`` creation of that file. Either holds a JSON
    record of the holder (pid, host, since) for the refusal's message.

    Parameters
    ----------
    directory : path
        The run directory (it must exist).
    kind : str, default "run"
        What the directory holds, for :class:`RunLockedError`'s message
        (``"reproduce run"``, ``"learn run"``).
    """

    def __init__(self, directory: StrPath, kind: str = "run") -> None:
        directory = Path(directory)
        self.directory = directory
        self.kind = kind
        self.path = directory / LOCK_FILE
        self._fd: int | None = None
        self._made_file = False

    def acquire(self) -> None:
        """Take the lock, or raise :class:`RunLockedError` naming its holder."""
        if fcntl is not None:
            self._acquire_flock()
        else:
            self._acquire_exclusive()

    def release(self) -> None:
        """Give the lock back (and remove the lock file); a no-op when not held."""
        fd, self._fd = self._fd, None
        if fd is not None:
            try:  # removed while still held: a process that opened it meanwhile sees it is gone and retries
                os.unlink(self.path)
            except OSError:
                pass
            os.close(fd)  # releases the flock
        if self._made_file:
            self._made_file = False
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass

    def _acquire_flock(self) -> None:
        for _ in range(_LOCK_TRIES):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
            keep = False
            try:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    holder = _parse_holder(os.pread(fd, 4096, 0))
                    if holder is not None:
                        raise RunLockedError(self.directory, holder["pid"], holder.get("host"), self.kind) from None
                    time.sleep(0.05)  # held, but the holder has not written its pid yet (or is releasing)
                    continue
                except OSError as error:
                    raise OSError(f"{self.path}: cannot lock the run directory ({error})") from error
                if not _same_file(fd, self.path):  # its holder removed it as we opened it: lock the new one
                    continue
                os.ftruncate(fd, 0)  # a killed holder's record
                os.pwrite(fd, _holder_record(), 0)
                self._fd, keep = fd, True
                return
            finally:
                if not keep:
                    os.close(fd)
        raise RunLockedError(self.directory, None, kind=self.kind)

    def _acquire_exclusive(self) -> None:
        for _ in range(_LOCK_TRIES):
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                try:
                    with open(self.path, "rb") as handle:
                        holder = _parse_holder(handle.read(4096))
                    age = time.time() - os.stat(self.path).st_mtime
                except FileNotFoundError:  # released meanwhile
                    continue
                if holder is None:
                    if age < _STALE_EMPTY_LOCK_SECONDS:
                        time.sleep(0.05)  # its maker is writing its pid
                        continue
                elif holder.get("host") != socket.gethostname() or _pid_alive(holder["pid"]):
                    raise RunLockedError(self.directory, holder["pid"], holder.get("host"), self.kind) from None
                try:  # stale: its holder is gone
                    os.unlink(self.path)
                except FileNotFoundError:
                    pass
                continue
            try:
                os.write(fd, _holder_record())
            finally:
                os.close(fd)
            self._made_file = True
            return
        raise RunLockedError(self.directory, None, kind=self.kind)


def _same_file(fd: int, path: Path) -> bool:
    try:
        now = os.stat(path)
    except FileNotFoundError:
        return False
    held = os.fstat(fd)
    return (held.st_dev, held.st_ino) == (now.st_dev, now.st_ino)


def _holder_record() -> bytes:
    record = {"pid": os.getpid(), "host": socket.gethostname(),
              "since": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    return (json.dumps(record) + "\n").encode()


def _parse_holder(data: bytes) -> dict[str, Any] | None:
    try:
        record = json.loads(data.decode())
    except (UnicodeDecodeError, ValueError):
        return None
    if not isinstance(record, dict) or not isinstance(record.get("pid"), int):
        return None
    return record


def _pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this machine runs (without signalling it)."""
    if pid <= 0:
        return False
    if sys.platform == "win32":  # os.kill(pid, 0) would end the process there
        import ctypes

        kernel32 = ctypes.windll.kernel32
        handle = kernel32.OpenProcess(0x1000, False, pid)  # PROCESS_QUERY_LIMITED_INFORMATION
        if not handle:
            return kernel32.GetLastError() == 5  # ERROR_ACCESS_DENIED: it exists
        code = ctypes.c_ulong()
        try:
            ok = kernel32.GetExitCodeProcess(handle, ctypes.byref(code))
        finally:
            kernel32.CloseHandle(handle)
        return not ok or code.value == 259  # STILL_ACTIVE
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def config_changes(old: Any, new: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """The settings in which two configurations differ: ``(dotted path, old, new)``, sorted by path."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new)):
            out += config_changes(old.get(key), new.get(key), f"{prefix}{key}.")
        return out
    return [] if old == new else [(prefix[:-1], old, new)]


def code_revision() -> str | None:
    """``git describe`` of the package's checkout (commit, ``-dirty`` with local
    changes), or None outside a git checkout."""
    import subprocess

    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=12"], capture_output=True,
                             text=True, timeout=10, cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def provenance_record(config: Mapping[str, Any], kind: str | None = None) -> dict[str, Any]:
    """What ``config.json`` holds: the run's kind, the configuration and its digest, the seed, the package
    versions, the code revision, the machine and the time of creation."""
    import importlib.metadata as metadata

    versions: dict[str, str | None] = {"python": platform.python_version()}
    for package in ("mtfactors", "numpy", "scipy", "scikit-learn", "numba", "dask", "distributed", "matplotlib"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    return {
        **({"kind": kind} if kind is not None else {}),
        "config": config,
        "digests": [config_digest(config)],
        "seed": config["seed"],
        "versions": versions,
        "code": code_revision(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
