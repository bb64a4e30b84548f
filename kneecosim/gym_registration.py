"""The tuning environment's Gymnasium id: ``gymnasium.make("kneecosim/Tuning-v0", **kwargs)`` builds
:class:`kneecosim.env.TuningEnv` with ``kwargs`` passed through (``fmu_dir``, ``config``,
``walker_parameters``, ``spread``, ``intact``).

The id is registered by :func:`register_envs`: when :mod:`kneecosim.env` is imported, and when ``kneecosim``
is imported (at once if Gymnasium is already loaded, else as soon as it is: ``import kneecosim`` stays
light, Gymnasium takes half a second to import). Gymnasium 1.x (the one the project needs) loads no plugin
entry points, so the package declares none. Nothing heavy is imported here.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys

ENV_ID = "kneecosim/Tuning-v0"
ENTRY_POINT = "kneecosim.env:TuningEnv"
_REGISTRY_MODULE = "gymnasium.envs.registration"


def register_envs() -> None:
    """Register :data:`ENV_ID` in Gymnasium's registry (idempotent)."""
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(id=ENV_ID, entry_point=ENTRY_POINT)


class _RegisterWhenGymnasiumLoads(importlib.abc.MetaPathFinder):
    """Finds nothing itself: wraps the loader of Gymnasium's registry module so that the id is registered
    right after that module has run, then leaves ``sys.meta_path``."""

    def find_spec(self, name, path, target=None):  # noqa: ANN001 - the finder protocol
        if name != _REGISTRY_MODULE:
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        loader = spec.loader
        run = loader.exec_module

        def exec_module(module) -> None:  # noqa: ANN001
            run(module)
            module.register(id=ENV_ID, entry_point=ENTRY_POINT)

        loader.exec_module = exec_module
        return spec


def register_on_import() -> None:
    """Have :data:`ENV_ID` registered now if Gymnasium is loaded, else as soon as it is."""
    if _REGISTRY_MODULE in sys.modules:
        register_envs()
    elif not any(isinstance(f, _RegisterWhenGymnasiumLoads) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterWhenGymnasiumLoads())
