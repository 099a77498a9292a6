"""Layer 0: errors and eager input checks, registries by short name, and numerical helpers for
XLA (stored values, ``sincos``, angle wrapping, branch-skipping updates). Imports nothing of jaxbrach."""
