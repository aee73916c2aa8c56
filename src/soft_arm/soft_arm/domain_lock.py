"""One run per ROS domain and namespace on this machine, claimed before any node starts.

Two runs on the same ``ROS_DOMAIN_ID`` and namespace would share every topic. The simulator
refuses to start next to another driver's states (cosserat_sim.ros.simulator_node), but by then
the second run's reference node and recorder are up: its latched ``<ns>/scenario`` and its
diagnostics reached the first run's bag, and the first run's report was scored against the
second run's scenario. So ``soft-arm launch`` holds an exclusive ``flock`` on a file per
(domain, namespace) for the whole run. It is free the moment the holder exits, however it exits
(the kernel drops the lock with the last descriptor, SIGKILL included), and costs no discovery
wait. Every process is limited to this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), so a
per-machine lock covers what can collide; runs started without the launcher still meet the
simulator's own check.

The lock files live in a directory only this user can write (:func:`lock_dir`): in a shared,
world-writable directory another local user could plant a symbolic link at a lock's path (the
PID written into the lock would then truncate and overwrite the link's target) or hold every
lock and block every run. The directory is opened once, without following a link, checked on
its descriptor (owner, mode), and the lock file is opened relative to that descriptor with
``O_NOFOLLOW``, so nothing can be swapped between the check and the open. A lock file is written
only when it is a regular file of this user's with a single link.
"""
from __future__ import annotations

import errno
import fcntl
import os
import re
import stat
import tempfile
from pathlib import Path

LOCK_DIR_ENV = "SOFT_ARM_LOCK_DIR"  #: overrides where the lock files live (same checks apply)
RUNTIME_DIR_ENV = "XDG_RUNTIME_DIR"  #: the user's runtime directory, preferred when it is safe
LOCK_SUBDIR = "soft-arm"  #: the lock directory inside $XDG_RUNTIME_DIR
DIR_MODE = 0o700
FILE_MODE = 0o600


class LockRefused(RuntimeError):
    """The run lock could not be taken (the run must not start); the message is one line."""


class DomainBusy(LockRefused):
    """Another run holds this domain and namespace."""


class UnsafeLock(LockRefused):
    """The lock directory or file is not safely this user's own (a link, another owner, writable
    by others, not a regular file)."""


def _fix_hint() -> str:
    return (f"remove it, or set {LOCK_DIR_ENV} to a directory of your own "
            f"(mode {DIR_MODE:04o})")


def _check_dir_stat(path: Path, st: os.stat_result) -> None:
    """Refuse a lock directory that is a link, not a directory, not owned by this user or
    writable by its group or others."""
    uid = os.geteuid()
    if stat.S_ISLNK(st.st_mode):
        raise UnsafeLock(f"lock directory {path} is a symbolic link: refused; {_fix_hint()}")
    if not stat.S_ISDIR(st.st_mode):
        raise UnsafeLock(f"lock directory {path} is not a directory: refused; {_fix_hint()}")
    if st.st_uid != uid:
        raise UnsafeLock(f"lock directory {path} is owned by uid {st.st_uid}, not by this user "
                         f"(uid {uid}): refused; {_fix_hint()}")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise UnsafeLock(f"lock directory {path} is writable by its group or others (mode "
                         f"{stat.S_IMODE(st.st_mode):04o}): refused; {_fix_hint()}")


def _runtime_dir() -> Path | None:
    """$XDG_RUNTIME_DIR when it is set, exists and is this user's alone; else None (the caller
    falls back to a directory of its own: a bad runtime dir is the session's, not ours)."""
    value = os.environ.get(RUNTIME_DIR_ENV, "").strip()
    if not value or not os.path.isabs(value):
        return None
    try:
        _check_dir_stat(Path(value), os.lstat(value))
    except (OSError, UnsafeLock):
        return None
    return Path(value)


def lock_dir() -> Path:
    """Where the lock files live: ``$SOFT_ARM_LOCK_DIR`` if set; else ``$XDG_RUNTIME_DIR/soft-arm``
    when the runtime dir is safe; else ``<tmp>/soft-arm-<uid>``. Not created or checked here
    (:func:`open_lock_dir` does both)."""
    override = os.environ.get(LOCK_DIR_ENV, "").strip()
    if override:
        return Path(override)
    runtime = _runtime_dir()
    if runtime is not None:
        return runtime / LOCK_SUBDIR
    return Path(tempfile.gettempdir()) / f"soft-arm-{os.geteuid()}"


def open_lock_dir(path: Path) -> int:
    """Create ``path`` (mode 0700) if missing and return a descriptor of it, opened without
    following a link and checked on that descriptor; raises UnsafeLock with one line."""
    try:
        if os.environ.get(LOCK_DIR_ENV, "").strip():
            # an override may name a fresh tree; its parents are the user's choice
            path.parent.mkdir(parents=True, exist_ok=True)
        os.mkdir(path, DIR_MODE)
    except FileExistsError:
        pass
    except OSError as exc:
        raise UnsafeLock(f"lock directory {path}: cannot create it ({exc.strerror}); "
                         f"set {LOCK_DIR_ENV} to a directory of your own") from None
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as exc:
        if exc.errno in (errno.ELOOP, errno.ENOTDIR):
            try:
                st = os.lstat(path)
            except OSError:
                pass
            else:
                _check_dir_stat(path, st)  # says which (a link, not a directory)
        raise UnsafeLock(f"lock directory {path}: cannot open it ({exc.strerror}); "
                         f"{_fix_hint()}") from None
    try:
        _check_dir_stat(path, os.fstat(fd))
    except BaseException:
        os.close(fd)
        raise
    return fd


def lock_name(domain_id: int, namespace: str) -> str:
    """The lock file's name for (domain_id, namespace)."""
    safe = re.sub(r"[^A-Za-z0-9_]+", "_", namespace.strip("/")) or "_root"
    return f"domain-{int(domain_id)}-{safe}.lock"


def lock_path(domain_id: int, namespace: str) -> Path:
    """The lock file's path for (domain_id, namespace) (see :func:`lock_dir`)."""
    return lock_dir() / lock_name(domain_id, namespace)


def _open_lock_file(dir_fd: int, path: Path) -> int:
    """Open (creating, mode 0600) the lock file in the checked directory, never through a link,
    and refuse it unless it is a regular file of this user's with one link."""
    flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK
    try:
        fd = os.open(path.name, flags, FILE_MODE, dir_fd=dir_fd)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise UnsafeLock(f"lock file {path} is a symbolic link: refused, nothing written; "
                             f"remove it") from None
        raise UnsafeLock(f"lock file {path}: cannot open it ({exc.strerror})") from None
    st = os.fstat(fd)
    uid = os.geteuid()
    problem = None
    if not stat.S_ISREG(st.st_mode):
        problem = "is not a regular file"
    elif st.st_uid != uid:
        problem = f"is owned by uid {st.st_uid}, not by this user (uid {uid})"
    elif st.st_nlink != 1:
        problem = f"has {st.st_nlink} hard links"
    if problem is not None:
        os.close(fd)
        raise UnsafeLock(f"lock file {path} {problem}: refused, nothing written; remove it")
    return fd


class DomainLock:
    """An exclusive claim on (domain_id, namespace) until :meth:`release` or process exit.

    Raises DomainBusy when another process holds it, UnsafeLock when the lock directory or file
    is not safely this user's (both LockRefused, one line each)."""

    def __init__(self, domain_id: int, namespace: str) -> None:
        self._fd: int | None = None
        self.path = lock_path(domain_id, namespace)
        dir_fd = open_lock_dir(self.path.parent)
        try:
            fd = _open_lock_file(dir_fd, self.path)
        finally:
            os.close(dir_fd)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise DomainBusy(
                f"another soft-arm run (pid {holder}) holds ROS_DOMAIN_ID={int(domain_id)}, "
                f"namespace {namespace}: two runs would steer each other; use another "
                f"--domain-id or --namespace") from None
        # a regular file of this user's with one link (checked above), held exclusively
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self._fd = fd

    def release(self) -> None:
        """Drop the claim (closing the descriptor drops the flock)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __del__(self) -> None:
        self.release()

    def __enter__(self) -> "DomainLock":
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
