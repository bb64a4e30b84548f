"""The command line in subprocesses, for the tests of issue 23 (stopped, shared and degraded safely): start a
command (with synthetic trials, ``tests/synthetic_cli.py``, or the real ones), await a state of it, signal it and
check that its whole process tree ends."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import psutil
import pytest

TESTS = Path(__file__).resolve().parent
STOP_S = 5.0
"""Every command ends within this long of SIGTERM or SIGINT, its whole process tree with it (issue 23)."""
SYNTHETIC = f"import sys; sys.path.insert(0, {str(TESTS)!r}); import synthetic_cli; sys.exit(synthetic_cli.main())"


def synthetic(*args: str, cwd: Path, env: dict[str, str] | None = None, **popen: object) -> subprocess.Popen:
    """``kneecosim ARGS`` with synthetic trials, started (not waited for)."""
    return subprocess.Popen([sys.executable, "-c", SYNTHETIC, *args], cwd=cwd, env={**os.environ, **(env or {})},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def kneecosim(*args: str, cwd: Path, **popen: object) -> subprocess.Popen:
    """``kneecosim ARGS`` (the real command line), started (not waited for)."""
    return subprocess.Popen([sys.executable, "-m", "kneecosim.cli", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **popen)


def await_condition(what: str, condition: Callable[[], bool], proc: subprocess.Popen, timeout: float = 60) -> None:
    """Poll ``condition`` until true (bounded); the command must still be running meanwhile."""
    deadline = time.monotonic() + timeout
    while not condition():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"the command ended (exit {proc.returncode}) before {what}: {err[-2000:]}")
        assert time.monotonic() < deadline, f"no {what} within {timeout:g} s"
        time.sleep(0.01)


def stop_and_check_tree(proc: subprocess.Popen, signum: int = signal.SIGTERM) -> tuple[int, str, str]:
    """Send ``signum`` to the command alone (as ``timeout`` or a scheduler does) and collect its exit: within
    :data:`STOP_S`, and no process of its tree left (children seen just before the signal, re-parented or not)."""
    tree = psutil.Process(proc.pid).children(recursive=True)
    t0 = time.monotonic()
    proc.send_signal(signum)
    try:
        stdout, stderr = proc.communicate(timeout=STOP_S)
        took = time.monotonic() - t0
        _, alive = psutil.wait_procs(tree, timeout=max(0.1, STOP_S - took))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        for child in tree:
            if child.is_running():
                child.kill()
    assert not alive, f"processes of the command's tree outlived it: {[(p.pid, p.cmdline()) for p in alive]}"
    return proc.returncode, stdout, stderr


def last_line(stderr: str) -> str:
    """The last line of a command's stderr, checked: there is one, and no traceback."""
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert lines, "nothing on stderr"
    return lines[-1]


def trial_files(folder: Path) -> list[Path]:
    """Every trial file under ``folder`` (a batch folder, or a comparison's nested ones)."""
    return sorted(folder.rglob("trial_*.parquet"))


def run(*argv: str, cwd: Path, timeout: float = 60) -> tuple[int, str, str]:
    """``kneecosim ARGV`` run to its end (bounded): exit code, stdout, stderr."""
    proc = kneecosim(*argv, cwd=cwd)
    stdout, stderr = proc.communicate(timeout=timeout)
    return proc.returncode, stdout, stderr


def run_in_process(*argv: str, cwd: Path) -> tuple[int, str, str]:
    """``kneecosim ARGV`` run in this process (:func:`kneecosim.cli.main`, with ``cwd`` as the working folder):
    exit code, stdout, stderr, as :func:`run` returns them. For a test that checks many error paths of the same
    command: each subprocess start costs 1-1.5 s of imports once the command gets past its parser (the trial, pandas,
    SciPy), so such a test keeps one case in a subprocess, for what only a process shows (the exit code a shell
    sees, nothing else on stderr), and checks the others here, where the modules are imported already. An
    argparse refusal (``SystemExit``) is its exit code."""
    import contextlib
    import io

    from kneecosim.cli import main

    out, err = io.StringIO(), io.StringIO()
    previous = Path.cwd()
    os.chdir(cwd)  # the commands' relative paths (--out, build/policy.json, build/fmus) are the working folder's
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(argv))
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 2
    finally:
        os.chdir(previous)
    return code, out.getvalue(), err.getvalue()


def synthetic_in_process(*argv: str, cwd: Path, monkeypatch: pytest.MonkeyPatch,
                         env: dict[str, str] | None = None) -> tuple[int, str, str]:
    """:func:`synthetic` run to its end in this process (:func:`run_in_process` with the synthetic trials in the
    place of the real ones, as ``synthetic_cli.main`` puts them, and ``env`` set, both until the test ends): for a
    test of what the commands do with a folder, not of their processes or signals, whose subprocesses would each
    pay the command line's start. The batch's worker processes are real: they inherit ``env`` and import the
    trial functions from ``tests/synthetic_cli.py`` (on the ``sys.path`` they inherit)."""
    import synthetic_cli

    import kneecosim.batch
    import kneecosim.compare

    monkeypatch.setattr(kneecosim.batch, "tuning_trial", synthetic_cli.synthetic_trial)
    monkeypatch.setattr(kneecosim.batch, "verbose_tuning_trial", synthetic_cli.synthetic_trial)
    monkeypatch.setattr(kneecosim.compare, "comparison_trial", synthetic_cli.synthetic_comparison_trial)
    for name, value in (env or {}).items():
        monkeypatch.setenv(name, value)
    return run_in_process(*argv, cwd=cwd)
