"""Shared fixtures: the FMUs are built once per session by the real pipeline (cached by input hash)."""

from __future__ import annotations

import fcntl
import signal
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

# A suite started in the background by a non-interactive shell (`make check &`) inherits SIGINT ignored, as POSIX
# shells start such jobs, and so would every command the tests start; the Ctrl-C tests need it delivered (with it
# ignored, a batch sent Ctrl-C ran to its end and exited 0). Each xdist worker loads this file too.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "build" / "fmus"

REALTIME_PASSES = ("realtime and not acceptance", "acceptance and realtime")
"""The ``-m`` expressions of the Makefile's passes of paced tests (``make test``, ``make check``): every test they
select is marked ``realtime``."""


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    """In a pass of paced tests alone, a test file whose text never names the ``realtime`` marker is not imported:
    collecting all 70 files to keep the 7 that hold such tests took about 6 s of that serial pass. Sound because
    a marker is named where it is applied (``pytest.mark.realtime``, ``pytestmark``, a ``pytest.param``'s marks),
    which :func:`pytest_collection_modifyitems` checks on every run that collects a file whole."""
    if (config.getoption("markexpr") in REALTIME_PASSES and collection_path.suffix == ".py"
            and collection_path.name.startswith("test_")):
        return "realtime" not in collection_path.read_text(encoding="utf-8")
    return None


@pytest.hookimpl(tryfirst=True)  # before -m deselects: every collected test is seen
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """A test marked ``realtime`` in a file whose text does not say so would be skipped by the paced passes'
    filter (:func:`pytest_ignore_collect`): an error in any run, the parallel pass of ``make test`` first."""
    hidden = sorted({str(item.path) for item in items if item.get_closest_marker("realtime") is not None
                     and "realtime" not in item.path.read_text(encoding="utf-8")})
    if hidden:
        raise pytest.UsageError(f"tests marked realtime in files that do not name the marker (the paced passes "
                                f"would not collect them): {hidden}")


@pytest.fixture(scope="session")
def fmu_dir() -> Path:
    """Folder holding every FMU of the project, built (or taken from cache) by ``kneecosim.fmu_models.build_fmus``."""
    from kneecosim.fmu_models import build_fmus

    build_fmus(FMU_DIR)
    return FMU_DIR


@pytest.fixture(scope="session")
def actuator_fmu(fmu_dir: Path) -> Path:
    return fmu_dir / "actuator.fmu"


def _built_once(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory, name: str,
                build: Callable[[Path], None]) -> Path:
    """``name`` made by ``build(path)`` once per test run, not once per pytest-xdist worker: the workers share
    the run's base temporary folder, and the first worker to need the file builds it under an exclusive lock
    while the others wait for it (a worker that never needs it never waits)."""
    base = tmp_path_factory.getbasetemp()
    if hasattr(request.config, "workerinput"):  # an xdist worker: its folder sits in the run's
        base = base.parent
    folder = base / "shared"
    folder.mkdir(exist_ok=True)
    path = folder / name
    with open(folder / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.exists():
            build(path)  # every builder writes through kneecosim.files: the file appears whole or not at all
    return path


@pytest.fixture(scope="session")
def policy_file(fmu_dir: Path, request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An initial policy from a short training session on the training subject (one policy-iteration
    round of two trials; the CLI's default runs two rounds of four): shared by every test that tunes,
    trained once per test run."""
    from kneecosim.models.subjects import training_subject
    from kneecosim.training import train_policy

    def build(path: Path) -> None:
        train_policy(fmu_dir, path, walker_parameters=training_subject(), rounds=2, trials=2, progress=None,
                     subject="transfer")

    return _built_once(request, tmp_path_factory, "policy.json", build)


@pytest.fixture(scope="session")
def dhdp_networks_file(fmu_dir: Path, policy_file: Path, request: pytest.FixtureRequest,
                       tmp_path_factory: pytest.TempPathFactory) -> Path:
    """dHDP networks from a short training session on the training subject (two critic-only trials and
    two online ones; the CLI's default runs more): shared by the tests of the pretrained dHDP, trained once
    per test run."""
    from kneecosim.dhdp_training import PretrainingConfig, pretrain_dhdp
    from kneecosim.tuner.tuning import Policy

    def build(path: Path) -> None:
        pretrain_dhdp(fmu_dir, path, Policy.load(policy_file), session=PretrainingConfig(critic_trials=2, trials=2),
                      progress=None)

    return _built_once(request, tmp_path_factory, "dhdp.json", build)


KERNEL = "kneecosim-test"
"""The Jupyter kernel of the notebook tests (tests/test_notebooks.py, tests/test_notebook_co_adaptation.py)."""


@pytest.fixture(scope="module")
def kernel() -> Iterator[str]:
    """A kernelspec whose argv runs ``sys.executable``, found through ``JUPYTER_PATH`` (temporary folder)."""
    import tempfile

    from ipykernel.kernelspec import install
    from jupyter_client.kernelspec import KernelSpecManager

    with tempfile.TemporaryDirectory(prefix="kneecosim-kernel-") as prefix, pytest.MonkeyPatch.context() as mp:
        install(kernel_name=KERNEL, display_name="kneecosim test", prefix=prefix)
        mp.setenv("JUPYTER_PATH", str(Path(prefix) / "share" / "jupyter"))
        spec = KernelSpecManager().get_kernel_spec(KERNEL)
        assert spec.argv[0] == sys.executable, spec.argv
        yield KERNEL
