"""Atomic writes: a file users keep is complete or absent, never half written.

Each writer goes through a temporary file beside the target (same folder, so the final rename is
atomic on one file system) and renames it onto the target only once it is whole.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile


@contextlib.contextmanager
def atomic_output(path: str):
    """Yield a temporary path beside ``path`` (same suffix); move it onto ``path`` on success."""
    folder, base = os.path.split(os.path.abspath(path))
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
