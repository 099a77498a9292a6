"""Execute the notebooks top to bottom and save them with their outputs.

    python notebooks/execute.py                 # full mode, in place
    JAXBRACH_QUICK=1 python notebooks/execute.py --out DIR   # quick mode (what the tests run)

Quick mode (``JAXBRACH_QUICK=1``) is read by each notebook: small batches, short horizons.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

import nbformat
from nbclient import NotebookClient

HERE = os.path.dirname(os.path.abspath(__file__))
NOTEBOOKS = sorted(f for f in os.listdir(HERE) if f.endswith(".ipynb"))


def execute(path: str, out: str, timeout: int = 1200) -> None:
    """Run notebook ``path`` in its own folder; write the executed copy to ``out`` atomically."""
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": HERE}}).execute()
    fd, tmp = tempfile.mkstemp(suffix=".ipynb", dir=os.path.dirname(os.path.abspath(out)))
    os.close(fd)
    nbformat.write(nb, tmp)
    os.chmod(tmp, 0o644)
    os.replace(tmp, out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebooks to run (default: all)")
    parser.add_argument("--out", help="folder for the executed copies (default: in place)")
    args = parser.parse_args(argv)
    for name in args.names or NOTEBOOKS:
        src = os.path.join(HERE, os.path.basename(name))
        dst = os.path.join(args.out, os.path.basename(name)) if args.out else src
        print(f"executing {os.path.basename(src)} ...", file=sys.stderr, flush=True)
        execute(src, dst)
    return 0


if __name__ == "__main__":
    sys.exit(main())
