"""Atomic ``.npz`` checkpoints of arrays and pytrees (no pickle).

A checkpoint holds named arrays plus a ``fingerprint`` string describing the run that wrote it,
so a resumed run refuses a checkpoint of a different run instead of silently mixing them.
"""

from __future__ import annotations

import os

import jax
import numpy as np

from jaxbrach import InputError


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


def load(path: str, fingerprint: str, templates: dict | None = None):
    """``(arrays, trees)`` from ``path``; ``trees`` rebuilt on the structure of ``templates``.

    Raises :class:`InputError` if the checkpoint was written by a run with another fingerprint.
    """
    with np.load(path, allow_pickle=False) as data:
        if str(data["fingerprint"]) != fingerprint:
            raise InputError(
                f"checkpoint {path} was written by a different run; delete it or choose another output folder"
            )
        arrays = {k[2:]: data[k] for k in data.files if k.startswith("a:")}
        trees = {}
        for name, template in (templates or {}).items():
            leaves, treedef = jax.tree.flatten(template)
            trees[name] = jax.tree.unflatten(treedef, [data[f"t:{name}:{i}"] for i in range(len(leaves))])
    return arrays, trees
