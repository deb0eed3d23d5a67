"""The subdominant eigenvalues and Reif's verdict of every surface scheme, as markdown tables.

    python examples/analysis_table.py [--valence 3-12] [--boundary-valence 2-12] [--schemes loop,...]

prints two tables (interior valences, then boundary valences), one row per valence and one column
per scheme: ``lambda_1`` (boundary: ``lambda_1, lambda_2``) of the matrix that
:func:`subdiv_jax.analysis.analyse` builds from the scheme's own stencils, then ``yes`` where
Reif's eigenvalue condition holds and the characteristic map is regular and injective (C1),
``Reif`` where only the eigenvalue condition holds, ``no`` where it fails. Dual schemes are
analysed around an ``n``-gon (``valence`` is ``n``) and have no boundary column (see
:mod:`subdiv_jax.analysis.dual`); schemes analysed over two steps give the two-step eigenvalue.
docs/analysis_table.md is this script's output.
"""

from __future__ import annotations

import argparse

from subdiv_jax import analysis as an
from subdiv_jax.analysis_cli import parse_valences
from subdiv_jax.errors import SubdivError


def verdict(r) -> str:
    return "yes" if r.smooth else ("Reif" if r.reif else "no")


def cell(scheme: str, n: int, boundary: bool, notes: dict) -> tuple[str, int | None]:
    """The table cell of ``scheme`` at valence ``n`` and the steps of its matrix (``-`` and
    ``None`` where it cannot be analysed; ``notes`` keeps the first reason per scheme)."""
    try:
        r = an.analyse(scheme, n, boundary)
    except SubdivError as e:
        notes.setdefault(scheme, str(e))
        return "-", None
    lam = r.subdominant[:2] if boundary else r.subdominant[:1]
    return ", ".join(an.format_eigenvalue(x, 5) for x in lam) + " " + verdict(r), r.local.steps


def table(schemes, valences, boundary: bool) -> str:
    """A markdown table: rows ``valences``, columns ``schemes``."""
    notes: dict = {}
    cells = {s: [cell(s, n, boundary, notes) for n in valences] for s in schemes}
    heads = []
    for s in schemes:
        steps = {k for _, k in cells[s] if k is not None}
        heads.append(f"`{s}`" + (" (2 steps)" if steps == {2} else ""))
    lines = ["| " + ("boundary valence" if boundary else "valence") + " | " + " | ".join(heads) + " |",
             "|" + "---|" * (len(schemes) + 1)]
    for i, n in enumerate(valences):
        lines.append(f"| {n} | " + " | ".join(cells[s][i][0] for s in schemes) + " |")
    for s, why in notes.items():
        lines += ["", f"`-` under `{s}`: {why}."]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--valence", default="3-12", help="interior valences (default %(default)s)")
    parser.add_argument("--boundary-valence", default="2-12", help="boundary valences (default %(default)s)")
    parser.add_argument("--schemes", default=None, help="comma list (default: every surface scheme)")
    args = parser.parse_args(argv)
    schemes = args.schemes.split(",") if args.schemes else list(an.surface_schemes())
    print(table(schemes, parse_valences(args.valence), False))
    print()
    primal = [s for s in schemes if s not in an.DUAL_SCHEMES]
    if primal:
        print(table(primal, parse_valences(args.boundary_valence), True))


if __name__ == "__main__":
    main()
