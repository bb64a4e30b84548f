"""The names and defaults that a batch's configuration (:mod:`kneecosim.batch_config`), a comparison
(:mod:`kneecosim.compare`) and the command line's parser share. They live here, in a module that imports nothing,
because the parser needs only them: importing :mod:`kneecosim.batch_config` for them would import the trial and its
pandas, SciPy and Gymnasium (about 1.2 s) before ``kneecosim batch`` could even reject a bad option."""

from __future__ import annotations

CONFIG_KEYS = ("trials", "seed", "spread", "tuning", "policy", "subject", "walker", "walker_parameters", "actuator",
               "fmu_dir", "initial_impedance", "actuator_parameters", "compensation", "tuner", "nominal_impedance",
               "serve_leg", "subject_model", "safe_envelope")
"""The keys of a batch configuration file (``docs/architecture.md``, "Batch folders")."""
DEFAULT_TUNER = "policy-iteration"
"""The tuner of a batch that names none: the paper's policy iteration (:mod:`kneecosim.tuner.tuners`)."""
ZERO_POLICY = "zero"
"""The reserved policy name: start from zero gains (no transfer), on the command line (``--policy zero``)
and in a configuration file (``policy = "zero"``)."""
COMPARE_MODES = ("sim", "human")
"""The protocols of ``kneecosim compare --mode``: the paper's simulation one and its human-experiment one."""
