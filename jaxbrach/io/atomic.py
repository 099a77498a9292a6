"""Atomic writes: a file users keep is complete or absent, never half written.

Each writer goes through a temporary file beside the target (same folder, so the final rename is
atomic on one file system) and renames it onto the target only once it is whole.

Output paths follow one rule (docs/cli.md): :func:`check_output_path` refuses, before any work, a
path under a regular file or in a folder that cannot be written; a missing folder is created
when the file is written (:func:`make_parent`, which every writer here calls). Work that took
long is not lost to a failed final write: :func:`write_fallback` puts it in the current folder
or the system's temporary folder and says where.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile

from ..core.errors import InputError


def _nearest_existing(folder: str) -> str:
    """``folder`` or its nearest ancestor that exists (a folder, or a file in the way)."""
    while not os.path.exists(folder):
        parent = os.path.dirname(folder)
        if parent == folder:
            break
        folder = parent
    return folder


def check_output_path(option: str, path, *, suffixes: tuple[str, ...] = (), folder: bool = False):
    """Check that ``path`` (a file, or with ``folder`` a folder) can be written; returns it.

    The rule of every command: a missing folder (the file's, or ``path`` itself with ``folder``)
    is created, with its parents, when the output is written; a path under a regular file, a
    folder where a file is asked for (or a file where a folder is), a suffix not in ``suffixes``
    and a folder that cannot be written are refused with an :class:`InputError` naming
    ``option``. Writability is tested by creating and removing a temporary file in the nearest
    folder that exists. Nothing is left behind either way. ``path`` ``None``: nothing to check.
    """
    if path is None:
        return None
    text = os.fspath(path)
    if not text.strip():
        raise InputError(f"{option}={text!r} must be a path")
    if suffixes and not text.lower().endswith(tuple(s.lower() for s in suffixes)):
        raise InputError(f"{option}={text!r} must end in {' or '.join(suffixes)}")
    full = os.path.abspath(text)
    if folder:
        if os.path.exists(full) and not os.path.isdir(full):
            raise InputError(f"{option}={text!r} is a file, not a folder")
        target = full
    else:
        if os.path.isdir(full) or text.endswith(("/", os.sep)):
            raise InputError(f"{option}={text!r} is a folder; give a file name")
        target = os.path.dirname(full)
    existing = _nearest_existing(target)
    if not os.path.isdir(existing):
        raise InputError(f"{option}={text!r}: {existing!r} is a file, so nothing can be written under it")
    try:
        fd, probe = tempfile.mkstemp(prefix=".jaxbrach-write-test-", dir=existing)
    except OSError as err:
        what = f"folder {existing!r}" if existing == target else f"cannot create {target!r}: folder {existing!r}"
        raise InputError(f"{option}={text!r}: {what} is not writable ({err.strerror})") from None
    os.close(fd)
    os.remove(probe)
    return text


def make_parent(path: str) -> str:
    """Create the folder of the file ``path`` (and its parents) if missing; returns ``path``."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    return path


def write_fallback(path: str, text: str) -> str:
    """Write ``text``, which could not be written to ``path``, to a new file named after it in the
    current folder, or failing that in the system's temporary folder; returns the path written.
    Raises the last :class:`OSError` when neither can be written."""
    stem, suffix = os.path.splitext(os.path.basename(os.path.abspath(path)))
    error = None
    for folder in (os.getcwd(), tempfile.gettempdir()):
        try:
            fd, fallback = tempfile.mkstemp(prefix=f"{stem or 'result'}-unsaved-", suffix=suffix, dir=folder)
        except OSError as err:
            error = err
            continue
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.chmod(fallback, 0o644)
        except OSError as err:
            error = err
            with contextlib.suppress(OSError):
                os.remove(fallback)
            continue
        return fallback
    raise error


@contextlib.contextmanager
def atomic_output(path: str):
    """Yield a temporary path beside ``path`` (same suffix); move it onto ``path`` on success.
    A missing folder of ``path`` is created first."""
    folder, base = os.path.split(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=os.path.splitext(base)[1], dir=folder)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_text(path: str, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_output(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)


def write_json(path: str, doc) -> None:
    """Write ``doc`` as indented JSON (one trailing newline) to ``path`` atomically."""
    write_text(path, json.dumps(doc, indent=1) + "\n")


def save_figure(fig, path: str, dpi: int = 110) -> None:
    """Save the matplotlib figure ``fig`` to ``path`` atomically, then close it."""
    import matplotlib.pyplot as plt  # noqa: PLC0415 (matplotlib loads only when a figure is saved)

    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
