"""kneecosim's HIL wire protocol (``cosim/hil_protocol.py`` of this repository) for the OSL environment.

The module is loaded from its file in the repository rather than copied (:mod:`kneecosim_osl.shared`), so that both
sides of the process boundary speak one codec.
"""

from __future__ import annotations

from kneecosim_osl.shared import load_cosim_module

hil_protocol = load_cosim_module("hil_protocol")
