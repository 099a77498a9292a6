"""Atomic ``.npz`` checkpoints of arrays and pytrees (no pickle).

A checkpoint holds named arrays plus a ``fingerprint`` string describing the run that wrote it,
so a resumed run refuses a checkpoint of a different run instead of silently mixing them.
"""

from __future__ import annotations

import os
import zipfile

import jax
import numpy as np

from jaxbrach import InputError


class Mismatch(InputError):
    """A readable checkpoint written by a run with another fingerprint."""


def save(path: str, fingerprint: str, arrays: dict, trees: dict | None = None) -> None:
    """Write ``arrays`` (name -> array) and the leaves of each pytree in ``trees`` atomically."""
    payload = {f"a:{k}": np.asarray(v) for k, v in arrays.items()}
    for name, tree in (trees or {}).items():
        for i, leaf in enumerate(jax.tree.leaves(tree)):
            payload[f"t:{name}:{i}"] = np.asarray(leaf)
    payload["fingerprint"] = np.asarray(fingerprint)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as fh:
        np.savez(fh, **payload)
    os.replace(tmp, path)


def _read(path: str, name: str, data):
    """The array ``name`` of the open archive ``data``; :class:`InputError` naming the file and
    the field for a missing, truncated or pickled (object) entry."""
    if name not in data.files:
        raise InputError(f"{path}: {name}: missing (not a checkpoint of this kind, or written by another version)")
    try:
        return data[name]
    except ValueError as err:  # object arrays need pickle, which is never loaded
        if "pickle" in str(err):
            raise InputError(f"{path}: {name}: holds pickled (object) data, which is never loaded") from None
        raise InputError(f"{path}: {name}: unreadable ({err})") from None
    except (OSError, EOFError, zipfile.BadZipFile) as err:
        raise InputError(f"{path}: {name}: truncated or damaged ({err})") from None


def load(path: str, fingerprint: str, templates: dict | None = None):
    """``(arrays, trees)`` from ``path``; ``trees`` rebuilt on the structure of ``templates``.

    Never unpickles (``allow_pickle=False``). Raises :class:`InputError` naming the file (and the
    entry) for a missing, truncated, junk or pickled file, and :class:`Mismatch` (an
    :class:`InputError`) if the checkpoint was written by a run with another fingerprint.
    """
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
        data = np.load(path, allow_pickle=False) if magic[:2] == b"PK" else None
    except FileNotFoundError:
        raise InputError(f"{path}: cannot read: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: cannot read: it is a folder") from None
    except OSError as err:
        raise InputError(f"{path}: cannot read: {err.strerror or err}") from None
    except (ValueError, EOFError, zipfile.BadZipFile) as err:
        raise InputError(f"{path}: not a readable .npz archive (truncated or damaged: {err})") from None
    if data is None:
        what = "a pickle, which is never loaded" if magic[:1] == b"\x80" else "not an .npz archive"
        raise InputError(f"{path}: {what} (a checkpoint is an .npz file written by the tuner)")
    with data:
        if str(_read(path, "fingerprint", data)) != fingerprint:
            raise Mismatch(
                f"checkpoint {path} was written by a different run; delete it or choose another output folder"
            )
        arrays = {k[2:]: _read(path, k, data) for k in data.files if k.startswith("a:")}
        trees = {}
        for name, template in (templates or {}).items():
            leaves, treedef = jax.tree.flatten(template)
            trees[name] = jax.tree.unflatten(treedef, [_read(path, f"t:{name}:{i}", data) for i in range(len(leaves))])
    return arrays, trees
