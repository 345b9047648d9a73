"""The run directory: the recorded configuration and the finished jobs, written atomically.

``DIR/config.json`` records the resolved configuration (with the package
versions, the code revision and the machine); a run into a directory made
with another configuration refuses. Each finished job is one ``.npz`` in
``DIR/jobs/`` (JSON metadata, never pickle); running again loads what is
there and runs only what is missing.

What a run can rely on:

- **Atomic jobs.** A job's file is written to a temporary file beside its
  final name, flushed to the disk (``fsync``) and renamed: ``DIR/jobs/`` holds
  only complete job files. A failed write (a full disk, a quota, an I/O error)
  removes its temporary file and raises an ``OSError`` naming the file; the jobs
  finished before are kept and the same command again resumes.
- **One writer.** ``RunDirectory(..., lock=True)`` (what ``reproduce`` does)
  holds an exclusive lock on ``DIR/.lock`` until :meth:`RunDirectory.close`
  (or the end of its ``with`` block, or of the process): a second writer of the
  same directory refuses at once with :class:`RunLockedError` naming the
  holder's pid. The lock is ``flock`` (released by the kernel when its holder
  dies, so a killed run never blocks the next; the file, holding the pid, is
  removed on release); without ``fcntl`` (Windows) it is a file made with
  ``O_EXCL`` holding the pid, taken over when that process is gone. Readers
  (``lock=False``) take no lock.
- **Resume.** The writer removes the temporary files a killed run left. A
  damaged job file (truncated, or failing the zip archive's checksums: harm
  done after it was written) is moved aside to ``NAME.npz.corrupt`` and its
  job runs again (listed in :attr:`RunDirectory.set_aside`); an intact file
  that is not this job's (another job, configuration or format version) is
  refused. A reader (``lock=False``) refuses a damaged file too.
"""

from __future__ import annotations

import errno
import json
import os
import platform
import socket
import sys
import time
import zipfile
import zlib
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np

from .._validation import StrPath
from ..data import atomic_write, atomic_write_text, load_npz
from .config import config_digest
from .grid import job_name

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: the O_EXCL lock file
    fcntl = None  # type: ignore[assignment]

JOB_FORMAT = "mtfactors.reproduce-job"
JOB_FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
JOBS_DIR = "jobs"
LOCK_FILE = ".lock"
_TEMPORARY = "tmp*.tmp"  # the names of data.atomic_write's temporary files
_LOCK_TRIES = 40  # x 0.05 s: a holder between taking the lock and writing its pid
_STALE_EMPTY_LOCK_SECONDS = 10.0  # an empty O_EXCL lock file this old: its maker died before writing its pid


class RunLockedError(ValueError):
    """Another process holds the lock of a run directory (``.path``, ``.pid``)."""

    def __init__(self, path: Path, pid: int | None, host: str | None = None) -> None:
        self.path = path
        self.pid = pid
        holder = "pid unknown" if pid is None else f"pid {pid}"
        if host is not None and host != socket.gethostname():
            holder += f" on {host}"
        super().__init__(f"another reproduce ({holder}) is writing {path}; wait for it or use another --out")


class RunDirectory:
    """The output directory of a run: its configuration and finished jobs.

    Parameters
    ----------
    path : str or path
    config : dict
        From :func:`~mtfactors.experiments.config.resolve_config`.
    lock : bool
        Hold the directory's exclusive lock until :meth:`close` (a context
        manager closes on exit): what a writer does. Without it the directory
        is only read, apart from creating it and its ``config.json`` when new.

    Raises
    ------
    ValueError
        When ``path`` holds a run of another configuration, or files that are
        not a run's; :class:`RunLockedError` (a ``ValueError``) when ``lock``
        and another process holds the lock.
    """

    def __init__(self, path: StrPath, config: dict[str, Any], *, lock: bool = False) -> None:
        self._lock: _Lock | None = None
        self.path = Path(path)
        self.config = config
        self.digest = config_digest(config)
        self.jobs_path = self.path / JOBS_DIR
        #: job files found damaged and moved aside by :meth:`load` (their jobs run again)
        self.set_aside: list[Path] = []
        config_path = self.path / CONFIG_FILE
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"--out {self.path}: exists and is not a directory")
        if lock:
            self._check_new_directory(config_path)  # before the lock file goes in
            self.path.mkdir(parents=True, exist_ok=True)
            self._lock = _Lock(self.path)
            self._lock.acquire()
        try:
            if config_path.exists():
                try:
                    stored = json.loads(config_path.read_text(encoding="utf-8"))
                    stored_config = stored["config"]
                except (OSError, ValueError, KeyError, TypeError) as error:
                    raise ValueError(f"{config_path}: unreadable run configuration ({error}); use another --out") \
                        from error
                if stored_config != config:
                    differences = ", ".join(_differences(stored_config, config)[:6])
                    raise ValueError(
                        f"{self.path} holds a run with another configuration ({differences}); "
                        "use another --out, or the same preset and options as that run"
                    )
                self.resumed = True
            else:
                self._check_new_directory(config_path)
                self.path.mkdir(parents=True, exist_ok=True)
                try:
                    atomic_write_text(config_path, json.dumps(_config_record(config), indent=2) + "\n")
                except OSError as error:
                    raise write_error(error, f"{config_path}: could not write the run configuration") from error
                self.resumed = False
            self.jobs_path.mkdir(exist_ok=True)
            if lock:
                self._remove_temporary_files()
        except BaseException:
            self.close()
            raise

    @property
    def locked(self) -> bool:
        """Whether this object holds the directory's lock."""
        return self._lock is not None

    def close(self) -> None:
        """Release the lock (if held); the object can still read."""
        lock, self._lock = getattr(self, "_lock", None), None
        if lock is not None:
            lock.release()

    def __enter__(self) -> RunDirectory:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # pragma: no cover - at interpreter shutdown
            pass

    def job_path(self, job: Mapping[str, Any]) -> Path:
        return self.jobs_path / f"{job_name(job)}.npz"

    def load(self, job: Mapping[str, Any]) -> dict[str, Any] | None:
        """The stored result of ``job``, or None when it has not finished.

        A damaged (unreadable) job file is moved aside and None returned when
        this object holds the lock; without the lock it is refused.
        """
        path = self.job_path(job)
        if not path.exists():
            return None
        try:
            meta, arrays = load_npz(path, JOB_FORMAT, JOB_FORMAT_VERSION)
        except ValueError as error:
            if not _damaged(path):
                raise
            if self._lock is None:
                raise ValueError(f"{error}; a damaged job file: reproduce with the same --out moves it aside "
                                 "and runs its job again") from error
            aside = _free_name(path.with_name(path.name + ".corrupt"))
            os.replace(path, aside)
            self.set_aside.append(aside)
            return None
        if meta.get("job") != job or meta.get("config_digest") != self.digest:
            raise ValueError(f"{path}: result of another job or configuration; remove it to run the job again")
        return {"rows": meta["rows"], "seconds": meta["seconds"], "cpu_seconds": meta.get("cpu_seconds"),
                "arrays": arrays}

    def save(self, job: Mapping[str, Any], result: Mapping[str, Any]) -> None:
        """Write a finished job atomically and durably (all of it, or nothing).

        Raises
        ------
        OSError
            Naming the file (and "disk full" for a full disk or quota) when
            the write fails; no partial file is left.
        """
        path = self.job_path(job)
        meta = {
            "format": JOB_FORMAT, "version": JOB_FORMAT_VERSION, "job": job, "config_digest": self.digest,
            "rows": result["rows"], "seconds": result["seconds"], "cpu_seconds": result.get("cpu_seconds"),
        }
        try:
            _savez_synced(path, meta, result.get("arrays", {}))
        except OSError as error:
            raise write_error(error, f"{path}: could not save the result of job {job_name(job)}",
                              "no partial file is left and the jobs finished before are kept; "
                              "run the same command again to resume") from error

    def _check_new_directory(self, config_path: Path) -> None:
        if config_path.exists() or not self.path.is_dir():
            return
        if any(entry.name != LOCK_FILE for entry in self.path.iterdir()):
            raise ValueError(
                f"--out {self.path}: not empty and not a reproduce run (no {CONFIG_FILE}); use a new directory"
            )

    def _remove_temporary_files(self) -> None:
        """The temporary files of writes a killed run left (only the lock's holder may)."""
        for directory in (self.path, self.jobs_path):
            for leftover in directory.glob(_TEMPORARY):
                try:
                    leftover.unlink()
                except FileNotFoundError:
                    pass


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


def _savez_synced(path: Path, meta: dict[str, Any], arrays: Mapping[str, Any]) -> None:
    """:func:`~mtfactors.data.atomic_savez` with the data on the disk before the
    rename (``fsync``) and the rename on the disk after it."""
    payload: dict[str, Any] = {"__meta__": np.array(json.dumps(meta))}
    for name, array in arrays.items():
        if name == "__meta__":
            raise ValueError("'__meta__' is reserved")
        payload[name] = np.asarray(array)

    def write(handle: IO[Any]) -> None:
        np.savez(handle, **payload)
        handle.flush()
        os.fsync(handle.fileno())

    atomic_write(path, write, binary=True)
    _fsync_directory(path.parent)


def _fsync_directory(directory: Path) -> None:
    if os.name != "posix":
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError:  # a file system that cannot sync a directory: the rename is still atomic
        pass
    finally:
        os.close(fd)


def _damaged(path: Path) -> bool:
    """Whether ``path`` fails the zip archive's own checks (truncated, or bytes
    changed: a bad central directory or a member's CRC-32), as against an intact
    file of another kind, version or size, which :func:`load_npz` refuses.
    Reads the members in chunks (``testzip``): never what a header claims."""
    try:
        with zipfile.ZipFile(path) as archive:
            return archive.testzip() is not None
    except (OSError, EOFError, ValueError, RuntimeError, NotImplementedError, zipfile.BadZipFile, zlib.error):
        return True


def _free_name(path: Path) -> Path:
    candidate, number = path, 1
    while candidate.exists():
        number += 1
        candidate = path.with_name(f"{path.name}.{number}")
    return candidate


class _Lock:
    """The exclusive lock of a run directory: ``flock`` on ``DIR/.lock``, else
    (no ``fcntl``) the ``O_EXCL`` creation of that file. Either holds a JSON
    record of the holder (pid, host, since) for the refusal's message."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.path = directory / LOCK_FILE
        self._fd: int | None = None
        self._made_file = False

    def acquire(self) -> None:
        if fcntl is not None:
            self._acquire_flock()
        else:
            self._acquire_exclusive()

    def release(self) -> None:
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
                        raise RunLockedError(self.directory, holder["pid"], holder.get("host")) from None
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
        raise RunLockedError(self.directory, None)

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
                    raise RunLockedError(self.directory, holder["pid"], holder.get("host")) from None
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
        raise RunLockedError(self.directory, None)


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


def _differences(old, new, prefix=""):
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new)):
            out += _differences(old.get(key), new.get(key), f"{prefix}{key}.")
        return out
    return [] if old == new else [f"{prefix[:-1]}: {json.dumps(old)} there, {json.dumps(new)} now"]


def _code_revision():
    """``git describe`` of the package's checkout (commit, ``-dirty`` with local
    changes), or None outside a git checkout."""
    import subprocess

    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=12"], capture_output=True,
                             text=True, timeout=10, cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _config_record(config):
    import importlib.metadata as metadata

    versions = {"python": platform.python_version()}
    for package in ("mtfactors", "numpy", "scipy", "scikit-learn", "numba", "dask", "distributed", "matplotlib"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    return {
        "config": config,
        "seed": config["seed"],
        "versions": versions,
        "code": _code_revision(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
