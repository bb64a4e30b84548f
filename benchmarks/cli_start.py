"""Start-up cost of the command line: ``kneecosim batch --trials -1 --out DIR`` (the parser built, the bad count
rejected, exit 2) against ``python -c pass`` (the interpreter alone), measured in the same run, interleaved, each
repeated and summarised by the median; reported as a ratio, which a busy machine moves less than the times.

Usage: ``python benchmarks/cli_start.py [--repeats R]``, with the interpreter whose ``kneecosim`` is measured (run
it with another checkout's ``.venv/bin/python`` to measure that checkout: the command is ``-m kneecosim.cli``).

Every test of the suite that starts the command line in a subprocess pays this start once; in the version before
the parser stopped importing the trial (kneecosim.batch_names), ``batch``'s parser imported pandas, SciPy and
Gymnasium first (``python -X importtime -m kneecosim.cli batch --trials -1``).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _elapsed(argv: list[str], expect: int, cwd: Path) -> float:
    """Wall time of one run of ``argv`` in ``cwd`` [s]; its exit code must be ``expect`` (a broken command is no
    baseline)."""
    start = time.perf_counter()
    code = subprocess.run(argv, capture_output=True, cwd=cwd).returncode
    elapsed = time.perf_counter() - start
    if code != expect:
        raise SystemExit(f"{' '.join(argv)} exited {code}, not {expect}")
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=15, help="runs of each (default: %(default)s)")
    args = parser.parse_args()
    import kneecosim

    # run in the checkout this interpreter's kneecosim is installed from: `python -m` puts the working folder first
    # on the path, so another checkout's folder would measure that checkout's code
    checkout = Path(kneecosim.__file__).resolve().parent.parent
    with tempfile.TemporaryDirectory() as tmp:
        cli = [sys.executable, "-m", "kneecosim.cli", "batch", "--trials", "-1", "--out", str(Path(tmp) / "b")]
        bare = [sys.executable, "-c", "pass"]
        _elapsed(cli, 2, checkout)  # warm the file cache (and the bytecode) before anything is timed
        times: dict[str, list[float]] = {"cli": [], "bare": []}
        for _ in range(args.repeats):  # interleaved, so that a change in the machine's load hits both alike
            times["cli"].append(_elapsed(cli, 2, checkout))
            times["bare"].append(_elapsed(bare, 0, checkout))
    cli_s, bare_s = statistics.median(times["cli"]), statistics.median(times["bare"])
    print(f"kneecosim from {checkout}")
    print(f"python -c pass:                      {bare_s * 1e3:7.1f} ms (median of {args.repeats})")
    print(f"kneecosim batch --trials -1 --out X: {cli_s * 1e3:7.1f} ms (median of {args.repeats})")
    print(f"ratio: {cli_s / bare_s:.1f}x the bare interpreter; the command line's own start "
          f"{(cli_s - bare_s) * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
