"""The command line's checks of the files and folders it is to write: before any work, one line each."""

from __future__ import annotations

import os

from haco_jax.config.flags import CLIError


def check_output_folder(folder: str, flag: str) -> None:
    """``folder`` (given as ``flag``, made on demand), or the nearest folder above it that exists,
    must be a writable folder: a one-line :class:`CLIError` otherwise, before any work."""
    from haco_jax.runs.folder import check_writable

    existing = os.path.abspath(folder)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        raise CLIError(f"{flag} {folder}: {existing} is a file, not a folder")
    try:
        check_writable(existing, f"; give {flag} a writable place")
    except PermissionError as err:
        raise CLIError(f"{flag} {folder}: {err}") from None


def check_output_file(path: str, flag: str = "--out") -> None:
    """The file ``path`` (given as ``flag``; default outputs: ``flag`` names where to put them
    instead) can be written: its folder exists and is writable, and it is not a folder itself."""
    from haco_jax.runs.folder import check_writable

    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    if os.path.isdir(path):
        raise CLIError(f"{path} is a folder; give {flag} a file path")
    if not os.path.isdir(folder):
        raise CLIError(f"{flag} {path}: its folder {folder} does not exist")
    try:
        check_writable(folder, f"; give {flag} a path somewhere writable")
    except PermissionError as err:
        raise CLIError(f"cannot write {os.path.basename(path)}: {err}") from None
