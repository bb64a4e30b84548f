"""kneecosim: co-simulation and reinforcement-learning tuning of a powered knee prosthesis that mirrors the
intact knee (``docs/architecture.md``). Kept to the version: every subpackage's import loads this file."""

__version__ = "0.1.0"

from kneecosim.gym_registration import register_on_import as _register_on_import  # noqa: E402

_register_on_import()  # gymnasium.make("kneecosim/Tuning-v0") (kneecosim/gym_registration.py)
