"""How often random parameters make the first stride: the density of the tuner's search space.

    python benchmarks/first_stride_density.py none 0 0.6      # the two-link robot at 0.6 rad
    python benchmarks/first_stride_density.py 0.6 0.5 0.6     # a 0.6 kg x 0.5 m tip-mass tail

Draws 4096 points of the curriculum's space (every coordinate z ~ N(0, 1.6^2), the spread of its
exploration draws) and runs stride 1 only (2 s, dt 4 ms, single-swing) from rest; prints the
fraction that grasps and the failures. Arguments: tail mass (kg, or ``none``), tail length (m),
slope (rad).
"""

import collections
import sys

import jax
import numpy as np

import jaxbrach as jb
from tuning import Task, evaluate, space, tail_of

tail = None if sys.argv[1] == "none" else tail_of(float(sys.argv[1]), float(sys.argv[2]))
slope = float(sys.argv[3])
sp = space("fl", 5, tail=tail)
task = Task(space=sp, strides=1, duration=2.0, dt=4e-3).validate()
f = jax.jit(jax.vmap(lambda z: evaluate(task, z, slope)))
z = (1.6 * np.random.default_rng(0).standard_normal((4096, sp.dim))).astype(np.float32)
_, s = f(z)
print(
    f"tail {sys.argv[1:3]}, slope {slope}: {sp.dim} coordinates, first stride made by "
    f"{float(np.mean(s.success)):.3%} of 4096 draws;",
    dict(collections.Counter(jb.FAILURES[int(k)] for k in s.failure)),
)
