"""Layer 2: the virtual oscillator, the elbow controllers (feedback linearization, sliding mode,
target dynamics), the tail laws, stride feedback and plan tracking."""
