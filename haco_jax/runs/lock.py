"""One writer per run folder: ``<run_dir>/.lock``.

:class:`RunLock` creates the lock file atomically (``os.open(O_CREAT | O_EXCL)``) holding JSON
``{"pid", "host", "started"}`` and keeps an ``fcntl.flock`` on it while held. A second writer gets
:class:`RunLockedError`. A lock left by a dead process (same host, pid gone, or its flock is
free) is taken over in place (flock the file, then rewrite it: of several processes taking over
at once exactly one wins) with one warning line on stderr; a lock from another host is never
taken over (its pid cannot be checked), the message says which file to delete.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import time

LOCK_NAME = ".lock"


class RunLockedError(RuntimeError):
    """The run folder is held by another live process; the message is one line."""


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def held_by_other(run_dir: str | os.PathLike) -> dict | None:
    """The lock info ``{pid, host, started}`` when another live process holds ``run_dir``'s
    lock (its flock is taken, or it is another host's), else None. Never blocks or writes."""
    lock = RunLock(run_dir)
    info = lock._read()
    if info is None or info.get("pid") == os.getpid():
        return None
    if info.get("host") not in (None, socket.gethostname()):
        return info
    return None if lock._flock_free() else info


class RunLock:
    """Exclusive lock on ``run_dir`` for the lifetime of a training run.

    Use as ``with RunLock(run_dir): ...`` or ``acquire()`` / ``release()``. ``acquire`` creates
    ``run_dir`` if needed and raises :class:`RunLockedError` ("<run_dir> is in use by pid N on
    host H since T; if that process is gone, delete <path>") when a live process holds it.
    ``release`` removes the lock file (only if it is still ours) and is idempotent.
    """

    def __init__(self, run_dir: str | os.PathLike):
        self.run_dir = os.path.abspath(os.fspath(run_dir))
        self.path = os.path.join(self.run_dir, LOCK_NAME)
        self._fd: int | None = None
        self._info: dict | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def _read(self) -> dict | None:
        try:
            with open(self.path) as f:
                info = json.load(f)
            return info if isinstance(info, dict) else {}
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return {}  # half-written or garbled: judged by its flock below

    def _flock_free(self) -> bool:
        """True when nobody holds an flock on the current lock file."""
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            return True
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False
        else:
            fcntl.flock(fd, fcntl.LOCK_UN)
            return True
        finally:
            os.close(fd)

    def _is_stale(self, info: dict) -> bool:
        """Whether the lock described by ``info`` was left by a process that is gone."""
        pid = info.get("pid")
        if not isinstance(pid, int):  # empty/garbled: a writer killed mid-write, or one starting
            try:
                old = time.time() - os.path.getmtime(self.path) > 2.0
            except OSError:
                return False
            return old and self._flock_free()
        if info.get("host") != socket.gethostname():
            return False  # another machine's process: its pid cannot be checked
        if pid == os.getpid():
            return False  # this process holds it (through another RunLock)
        # A live holder also keeps the flock, so a reused pid with a free flock is stale too.
        return not _pid_alive(pid) or self._flock_free()

    def acquire(self) -> RunLock:
        if self._fd is not None:
            return self
        os.makedirs(self.run_dir, exist_ok=True)
        for _ in range(5):
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                info = self._read()
                if info is None:
                    continue  # released meanwhile: try again
                if not self._is_stale(info):
                    raise RunLockedError(self._message(info)) from None
                fd = self._take_over()
                if fd is None:
                    continue  # another process took it over first, or it was released: judge again
                print(
                    f"warning: taking over the stale lock {self.path} "
                    f"(pid {info.get('pid', '?')} on host {info.get('host', '?')} is gone)",
                    file=sys.stderr,
                    flush=True,
                )
            else:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError as e:  # a stale-lock taker flocked the new file first: judge again
                    os.close(fd)
                    if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                        continue
                    raise
            self._info = {
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            }
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(self._info).encode(), 0)
            os.fsync(fd)
            self._fd = fd
            return self
        info = self._read() or {}
        raise RunLockedError(self._message(info))

    def _take_over(self) -> int | None:
        """Take over the (stale) lock file in place: the fd of it with our flock held, or None.

        The flock on the file itself is the arbiter, so two processes taking over the same stale
        lock at once cannot both win (deleting and re-creating it could: the second one would
        delete the first one's fresh lock). The file must still be the one at :attr:`path`
        once flocked (not released and re-created meanwhile)."""
        try:
            fd = os.open(self.path, os.O_RDWR)
        except FileNotFoundError:
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            if os.stat(self.path).st_ino != os.fstat(fd).st_ino:
                raise FileNotFoundError(self.path)
        except OSError:  # flocked by the winner of a race, or released / replaced meanwhile
            os.close(fd)
            return None
        return fd

    def _message(self, info: dict) -> str:
        return (
            f"{self.run_dir} is in use by pid {info.get('pid', '?')} on host {info.get('host', '?')} "
            f"since {info.get('started', '?')}; if that process is gone, delete {self.path}"
        )

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            if self._read() == self._info:  # not already taken over by someone else
                os.unlink(self.path)
        except OSError:
            pass
        finally:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
