"""``subdiv analyze``: the eigen-analysis of a scheme (:mod:`subdiv_jax.analysis`) from the shell.

::

    subdiv analyze SCHEME [--valence 3-12] [--boundary] [--beta loop|warren|NUMBER]
                          [--tension W] [--count 5] [-o OUTDIR]

prints one row per valence (the leading eigenvalues, Reif's eigenvalue condition, the
characteristic map's checks and the verdict) and, with ``-o``, writes ``SCHEME_spectrum.png``
(eigenvalue magnitudes against valence) and ``SCHEME_charmap.png`` (the characteristic maps, one
panel per valence) into ``OUTDIR``, each through a temporary file that replaces the target only
when complete. Curve schemes (``four_point``, ``two_point``, ``chaikin``, ``bspline``) take no
valence and give one row. Dual schemes (``doo_sabin``, ``midedge``, ``biquartic``) are analysed
around an n-gon: the valence is ``n``, and they take no ``--boundary``. Errors are one line ``subdiv: error: ...`` with exit status 2 (the
command line's convention).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from .command import EXIT_OK
from .errors import OptionError


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``analyze`` to the ``subdiv`` subcommands."""
    p = subparsers.add_parser(
        "analyze",
        help="eigen-analysis of a scheme around extraordinary vertices",
        description="Build the local subdivision matrix of SCHEME from its own stencils, print its "
        "leading eigenvalues and the smoothness criteria (Reif's condition, characteristic map) "
        "for each valence, and optionally write the spectrum and characteristic-map plots.",
    )
    p.add_argument("scheme", metavar="SCHEME", help="a surface scheme (loop, catmull_clark, ...) or a curve scheme (four_point, ...)")
    p.add_argument("--valence", default=None, metavar="RANGE",
                   help="valences: N, A-B or a comma list such as 3,5,7-9 (default 3-12; surfaces only; "
                   "dual schemes: the corners of the central n-gon)")
    p.add_argument("--boundary", action="store_true", help="analyse a boundary vertex (valence = its number of edges)")
    p.add_argument("--beta", default=None, metavar="BETA", help="Loop's beta: loop, warren or a number (loop only)")
    p.add_argument("--tension", default=None, type=float, metavar="W", help="tension of four_point or kobbelt or butterfly")
    p.add_argument("--count", type=int, default=5, metavar="K", help="eigenvalues to print per row (default: %(default)s)")
    p.add_argument("-o", "--output", metavar="OUTDIR", default=None, help="directory for the plots (created if missing)")
    p.set_defaults(run=run)
    return p


def parse_valences(text: str) -> list[int]:
    """``"3-12"``, ``"6"`` or ``"3,5,7-9"`` -> sorted distinct valences."""
    out: set[int] = set()
    for part in text.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m:
            raise OptionError(f"--valence: expected N, A-B or a comma list, got {text!r}")
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) else a
        if b < a:
            raise OptionError(f"--valence: empty range {part.strip()!r}")
        if b - a > 200:
            raise OptionError(f"--valence: range {part.strip()!r} is too long (at most 200 valences)")
        out.update(range(a, b + 1))
    return sorted(out)


def run(args: argparse.Namespace) -> int:
    from .startup import import_guarded

    import_guarded("jax", "subdiv_jax.analysis")
    from . import analysis

    curve = args.scheme in analysis.curve_schemes()
    if not curve and args.scheme not in analysis.surface_schemes():
        raise OptionError(
            f"unknown scheme {args.scheme!r}; surface schemes: {', '.join(analysis.surface_schemes())}; "
            f"curve schemes: {', '.join(analysis.curve_schemes())}"
        )
    if args.count < 1:
        raise OptionError(f"--count must be at least 1, got {args.count}")
    options = {}
    if args.beta is not None:
        from .schemes import SCHEMES

        with_beta = [name for name, cls in SCHEMES.items() if "beta" in cls.OPTIONS]
        if args.scheme not in with_beta:
            raise OptionError(f"--beta applies to {' or '.join(with_beta)} only, not {args.scheme}")
        options["beta"] = args.beta if args.beta in ("loop", "warren") else _number(args.beta, "--beta")
    if args.tension is not None:
        options["tension"] = args.tension
    if curve:
        if args.valence is not None:
            raise OptionError(f"{args.scheme} is a curve scheme: it takes no --valence")
        valences = [None]
    else:
        valences = parse_valences(args.valence or "3-12")
    out = Path(args.output) if args.output else None
    if out is not None:
        if out.exists() and not out.is_dir():
            raise OptionError(f"{out}: not a directory")
        out.mkdir(parents=True, exist_ok=True)

    results = [analysis.analyse(args.scheme, v, args.boundary, **options) for v in valences]
    _print_table(results, args.count, curve)
    if out is not None:
        import matplotlib

        matplotlib.use("Agg")
        stem = args.scheme + ("_boundary" if args.boundary else "")
        spectrum = out / f"{stem}_spectrum.png"
        charmap = out / f"{stem}_charmap.png"
        analysis.plot_spectrum(results, spectrum)
        _charmap_grid(results, charmap)
        print(f"wrote {spectrum} and {charmap}")
    return EXIT_OK


def _number(text: str, name: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise OptionError(f"{name}: expected loop, warren or a number, got {text!r}") from None


def _print_table(results, count: int, curve: bool) -> None:
    from .analysis import format_eigenvalue

    r0 = results[0]
    print(f"{r0.scheme}" + (" (boundary)" if r0.boundary else "") + "".join(f", {k}={v}" for k, v in r0.options.items())
          + f": {r0.local.steps} step{'s' if r0.local.steps > 1 else ''} per matrix"
          + (", around an n-gon (valence = n)" if r0.local.face_centred else ""))
    head = ["valence", "size"] + [f"lambda_{i}" for i in range(count)] + ["Reif", "map regular", "map injective", "smooth"]
    rows = []
    for r in results:
        lam = [format_eigenvalue(x, 5) for x in r.leading(count)] + [""] * max(0, count - len(r.eigenvalues))
        cm = r.characteristic_map
        rows.append(
            ["-" if curve else str(r.valence), str(len(r.eigenvalues))] + lam
            + [_yes(r.reif), "-" if cm is None else _yes(cm.regular), "-" if cm is None else _yes(cm.injective), _yes(r.smooth)]
        )
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(head)]
    print("  ".join(h.rjust(w) for h, w in zip(head, widths)))
    for row in rows:
        print("  ".join(c.rjust(w) for c, w in zip(row, widths)))


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def _charmap_grid(results, path: Path) -> None:
    import matplotlib.pyplot as plt

    from .analysis import plot_characteristic_map, save_figure

    n = len(results)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.4 * rows), squeeze=False)
    for ax, r in zip(axes.ravel(), results):
        plot_characteristic_map(r, ax=ax)
    for ax in axes.ravel()[n:]:
        ax.set_axis_off()
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
