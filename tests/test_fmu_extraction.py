"""FMU extraction folders (cosim/fmu_cache.py, held by cosim/fmu_component.py): shared while open, removed by
the last close(), by garbage collection or at interpreter exit when close() was forgotten, and never left by a failed
construction or set-up.

Each test points ``tempfile`` at a folder of its own, so the folders counted are only this test's
(other processes on the machine extract into the shared ``/tmp`` at the same time).
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import pytest

from kneecosim.cosim.fmu_component import FMUComponent


@pytest.fixture
def tmp_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The temporary directory extraction folders go to during the test."""
    root = tmp_path / "tmp"
    root.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(root))
    return root


def extractions(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if p.name.startswith("kneecosim-"))


def test_folder_is_shared_while_open_and_removed_by_the_last_close(actuator_fmu: Path, fmu_dir: Path,
                                                                   tmp_root: Path) -> None:
    a = FMUComponent(actuator_fmu, "a")
    b = FMUComponent(actuator_fmu, "b")
    w = FMUComponent(fmu_dir / "walker.fmu", "walker")
    a.setup(0.0, {})
    b.setup(0.0, {})
    assert a._unzip_dir == b._unzip_dir and a._unzip_dir.parent == tmp_root
    assert len(extractions(tmp_root)) == 2  # one per file
    a.close()
    assert b._unzip_dir.is_dir()  # b still runs from it
    b.get_outputs()
    b.close()
    b.close()  # idempotent
    assert extractions(tmp_root) == [w._unzip_dir.name]
    w.close()
    assert extractions(tmp_root) == []
    with FMUComponent(actuator_fmu, "again") as c:  # a later instance extracts afresh
        c.setup(0.0, {})
        assert c._unzip_dir.is_dir()
    assert extractions(tmp_root) == []


def test_forgotten_close_releases_the_folder_on_garbage_collection(actuator_fmu: Path, tmp_root: Path) -> None:
    c = FMUComponent(actuator_fmu, "forgotten")
    c.setup(0.0, {})
    folder = c._unzip_dir
    assert folder.is_dir()
    del c
    gc.collect()
    assert not folder.exists() and extractions(tmp_root) == []


def test_a_release_the_garbage_collector_runs_inside_an_acquisition_neither_deadlocks_nor_frees_the_hit(
        actuator_fmu: Path, tmp_root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A dropped component's release runs from a weakref finalizer, which the garbage collector can run on the very
    thread that is inside :func:`acquire_fmu` (an allocation there collects it). That release must not wait on the
    lock the thread already holds (it did: make test hung in a batch's worker), and must not free the extraction the
    acquisition has just found: it is applied when the acquisition ends, and the folder stays while it is held."""
    import threading

    import kneecosim.cosim.fmu_cache as cache

    first = cache.acquire_fmu(actuator_fmu)  # the dropped component's hold
    real_is_dir = Path.is_dir
    collected = []

    def is_dir_collecting(self: Path) -> bool:  # the hit's check, where the collector runs the finalizer
        if self == first.directory and not collected:
            collected.append(True)
            cache.release_fmu(first)
        return real_is_dir(self)

    monkeypatch.setattr(Path, "is_dir", is_dir_collecting)
    got = []
    t = threading.Thread(target=lambda: got.append(cache.acquire_fmu(actuator_fmu)), daemon=True)
    t.start()
    t.join(timeout=20)
    assert not t.is_alive(), "acquire_fmu deadlocked on a release made inside it"
    monkeypatch.setattr(Path, "is_dir", real_is_dir)
    assert collected and got and got[0] is first  # the hit, not a new extraction
    assert first.users == 1 and first.directory.is_dir()  # the deferred release applied; the new holder keeps it
    cache.release_fmu(got[0])
    assert not first.directory.exists() and extractions(tmp_root) == []


def test_forgotten_close_releases_the_folder_at_interpreter_exit(actuator_fmu: Path, tmp_path: Path) -> None:
    root = tmp_path / "child_tmp"
    root.mkdir()
    code = ("import sys\nfrom kneecosim.cosim.fmu_component import FMUComponent\n"
            f"c = FMUComponent({str(actuator_fmu)!r}, 'a')\nc.setup(0.0, {{}})\n"
            "keep = [c, c]\nprint(c._unzip_dir, flush=True)\n")
    env = {**os.environ, "TMPDIR": str(root)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()).parent == root  # it did extract there
    assert extractions(root) == []


def test_failed_construction_leaves_no_folder(actuator_fmu: Path, tmp_path: Path, tmp_root: Path) -> None:
    # an FMU that passes the archive checks but declares an output FMUComponent cannot handle
    bad = tmp_path / "integer.fmu"
    with zipfile.ZipFile(actuator_fmu) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                i = text.index('causality="output"')
                j = text.index("<Real", i)
                k = text.index("/>", j)
                text = text[:j] + "<Integer" + text[k:]  # the first output becomes an Integer, no attributes
                data = text.encode()
            zout.writestr(item, data)
    with pytest.raises(ValueError, match="is of type Integer"):
        FMUComponent(bad, "x")
    assert extractions(tmp_root) == []


def test_failed_set_up_leaves_no_folder(fmu_dir: Path, tmp_path: Path, tmp_root: Path) -> None:
    from kneecosim.cosim.component import ComponentError
    from kneecosim.cosim.system import SystemConfigError
    from kneecosim.trial import GaitCycles
    from kneecosim.tuner.impedance import nominal_impedance

    # a component whose setup() refuses its parameters, then closed
    c = FMUComponent(fmu_dir / "actuator.fmu", "actuator")
    with pytest.raises(ValueError, match="no parameter"):
        c.setup(0.0, {"no_such_parameter": 1.0})
    c.close()
    assert extractions(tmp_root) == []
    # a trial's system: the FMU refuses a parameter value in setup (the exception, still alive here,
    # holds the components, so only an explicit close can have removed their folders)
    with pytest.raises(ComponentError) as refused:
        GaitCycles(fmu_dir, nominal_impedance(), walker_parameters={"pelvis_mass": -5.0})
    assert "fmi2SetReal" in str(refused.value)
    assert extractions(tmp_root) == []
    # the walker's parameter is unknown: the system is not completed after the actuator was made
    with pytest.raises(SystemConfigError, match="no parameter"):
        GaitCycles(fmu_dir, nominal_impedance(), walker_parameters={"mass_scale": 1.1})
    assert extractions(tmp_root) == []
    # the walker's FMU is missing: same
    only_actuator = tmp_path / "only_actuator"
    only_actuator.mkdir()
    (only_actuator / "actuator.fmu").write_bytes((fmu_dir / "actuator.fmu").read_bytes())
    with pytest.raises((FileNotFoundError, SystemConfigError)):
        GaitCycles(only_actuator, nominal_impedance())
    assert extractions(tmp_root) == []


def test_a_worker_keeps_its_runs_fmus_extracted_between_jobs(actuator_fmu: Path, tmp_path: Path,
                                                              tmp_root: Path) -> None:
    """cosim.executors.execute keeps the FMUs of the folder it is given extracted (keep_extracted): the trials of one
    worker share one extraction, an in-process run lets go at its end, and a new folder replaces the old one."""
    from kneecosim.cosim.executors import FmuBundle, Job, LocalExecutor
    from kneecosim.cosim.fmu_cache import keep_extracted, let_go_kept

    def job(fmu_dir: Path, _arg: object) -> str:
        with FMUComponent(fmu_dir / "actuator.fmu", "a") as c:
            c.setup(0.0, {})
            return c._unzip_dir.name

    outcomes = []
    bundle = FmuBundle.from_paths({"actuator.fmu": actuator_fmu})
    LocalExecutor(workers=1).run([Job(k, job, None) for k in range(3)], bundle, lambda j, o: outcomes.append(o))
    assert all(o.ok for o in outcomes) and len({o.value for o in outcomes}) == 1  # one extraction for the 3 jobs
    assert extractions(tmp_root) == []  # let go at the end of the run

    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        d.mkdir()
        (d / "actuator.fmu").write_bytes(actuator_fmu.read_bytes())
    keep_extracted(a)
    keep_extracted(a)  # held once
    assert len(extractions(tmp_root)) == 1
    keep_extracted(b)  # the folder given last is the one held
    assert len(extractions(tmp_root)) == 1
    let_go_kept()
    assert extractions(tmp_root) == []
