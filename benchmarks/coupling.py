"""How much of each phase's error does its own impedance move? The full sensitivity across phases.

Usage: ``python benchmarks/coupling.py [--subject transfer] [--cycles 6]``

The per-phase learner (the paper's, and ``tuner/policy_iteration.py``) models phase p's errors
``x_p = [ΔP_p, ΔD_p]`` as moved by phase p's impedance change ``u_p`` only. This measures the whole
8 × 12 sensitivity of the errors (prosthesis − intact half a cycle earlier, as the tuner's state) to all
12 impedance values, by central differences of walks at the nominal impedance (the training session's
``kneecosim.training.estimate_full_sensitivity``: 10 % of K and B, 1.5° of θe), and prints, per feature and
impedance phase, the response's norm per scaled action (10 % of K, 10 % of B, 2° of θe together), and
the share of the squared response that the feature's own phase has: what the per-phase learner can
see; the rest reaches it as noise whenever another phase explores or learns.
"""

from __future__ import annotations

import argparse

import numpy as np

from kneecosim.fmus.locations import DEFAULT_FMU_DIR
from kneecosim.models.phases import PHASES
from kneecosim.models.subjects import load_subject
from kneecosim.training import estimate_full_sensitivity, walk_features
from kneecosim.tuner.impedance import nominal_impedance


def full_sensitivity(subject: str = "transfer", cycles: int = 6) -> np.ndarray:
    """The (4, 2, 4, 3) sensitivity of the errors (feature phase, feature) to the impedance (phase, value),
    per action unit (K in N·m/rad, B in N·m·s/rad, θe in degrees), by central differences at nominal."""
    measure = walk_features(DEFAULT_FMU_DIR, cycles, load_subject(subject), against_intact=True)
    return estimate_full_sensitivity(measure)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subject", default="transfer", help="virtual subject (default: %(default)s, the training one)")
    ap.add_argument("--cycles", type=int, default=6, help="cycles per walk (default: %(default)s)")
    args = ap.parse_args()
    base = nominal_impedance().values
    J = full_sensitivity(args.subject, args.cycles)
    scale = np.column_stack([0.1 * np.abs(base[:, 0]), 0.1 * np.abs(base[:, 1]), np.full(4, 2.0)])
    response = np.linalg.norm(J * scale[None, None], axis=3)  # (4, 2, 4)
    print(f"subject {args.subject}: error response per scaled action (10 % K, 10 % B, 2° θe), by impedance phase\n")
    print("| feature | " + " | ".join(f"{q} impedance" for q in PHASES)
          + " | own phase's share of the squared response |")
    print("|---|" + "---|" * 5)
    for what, r, unit in (("peak", 0, "deg"), ("duration", 1, "%")):
        for p, ph in enumerate(PHASES):
            row = response[p, r]
            share = row[p] ** 2 / np.sum(row ** 2)
            print(f"| {ph} {what} [{unit}] | " + " | ".join(f"{v:.2f}" for v in row) + f" | {100 * share:.0f} % |")


if __name__ == "__main__":
    main()
