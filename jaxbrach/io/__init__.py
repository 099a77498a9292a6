"""Layer 4: files users keep. Atomic writes, JSON parameter files and the named scenarios."""
