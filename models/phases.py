"""The four gait phases of the knee's finite-state machine, in the order used everywhere: stance flexion,
stance extension, swing flexion, swing extension (``docs/architecture.md``, "Conventions")."""

PHASES = ("STF", "STE", "SWF", "SWE")
"""Phase names, by phase index."""
STF, STE, SWF, SWE = range(4)
"""Phase indices (the FSMs' ``phase`` outputs)."""
