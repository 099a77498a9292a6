"""Benchmarks shipped with the package: ``jaxbrach bench`` runs :mod:`jaxbrach.bench.throughput` in
a fresh process (its peers, SciPy and diffrax, are the ``bench`` extra)."""
