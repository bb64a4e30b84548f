"""kneecosim: co-simulation and reinforcement-learning tuning of a powered knee prosthesis that mirrors the
intact knee (``docs/architecture.md``). Kept to the version: every subpackage's import loads this file."""

__version__ = "0.1.0"
