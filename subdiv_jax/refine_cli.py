"""``subdiv refine``: subdivide a mesh file from the command line.

::

    subdiv refine IN -o OUT [--scheme loop] [--levels 1] [--boundary edge_only|edge_and_corner]
                            [--beta loop|warren] [--x64] [--triangulate] [--quiet]

A failed run leaves no output file behind and never changes an existing one: the output is
written to a temporary file that replaces ``OUT`` only when it is complete.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path

from .command import EXIT_OK, PROG, warnings_as_lines
from .errors import FaceArityError, OptionError, SubdivError


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``refine`` to the ``subdiv`` subcommands."""
    from .prepared import BOUNDARY_MODES
    from .schemes import SCHEMES

    refine = subparsers.add_parser(
        "refine",
        help="subdivide a mesh file",
        description="Subdivide a mesh file and write the refined mesh. File types come from the "
        "extensions: .obj, .ply, .off, .stl, .glb (only .obj keeps polygons).",
    )
    refine.add_argument("input", metavar="IN", help="input mesh file")
    refine.add_argument("-o", "--output", metavar="OUT", required=True, help="output mesh file")
    refine.add_argument("--scheme", default="loop", choices=sorted(SCHEMES), help="subdivision scheme (default: %(default)s)")
    refine.add_argument("--levels", type=_levels, default=1, help="number of refinement steps (default: %(default)s)")
    refine.add_argument(
        "--boundary",
        default="edge_only",
        choices=BOUNDARY_MODES,
        help="boundary rule, as OpenSubdiv's: edge_only, or edge_and_corner to also pin vertices "
        "with one face (default: %(default)s)",
    )
    refine.add_argument(
        "--beta",
        default=None,
        choices=("loop", "warren"),
        help="Loop's vertex weight: Loop's original or Warren's 3/(8n) (default: loop; --scheme loop only)",
    )
    refine.add_argument("--x64", action="store_true", help="compute in float64 (default: float32)")
    refine.add_argument(
        "--triangulate", action="store_true", help="split polygons of the input into triangle fans first"
    )
    refine.add_argument("-q", "--quiet", action="store_true", help="do not print the summary line")
    refine.set_defaults(run=run)
    return refine


def run(args: argparse.Namespace) -> int:
    """Refine ``args.input`` into ``args.output``; returns the exit status."""
    import numpy as np

    from .startup import import_guarded

    import_guarded("jax", "subdiv_jax.plan")
    from .io import check_output_path, load_mesh, save_mesh
    from .plan import plan as make_plan
    from .prepared import check_output_size

    src, dst = Path(args.input), Path(args.output)
    check_output_path(dst)  # before any work
    with warnings_as_lines():
        vertices, faces = load_mesh(src, triangulate=args.triangulate)
        n_faces = len(faces)
        check_output_size(n_faces, args.levels)
        scheme_options = {}
        if args.beta is not None:
            from .schemes import SCHEMES

            with_beta = [name for name, cls in SCHEMES.items() if "beta" in cls.OPTIONS]
            if args.scheme not in with_beta:
                raise OptionError(f"--beta applies to --scheme {' or '.join(with_beta)} only, not {args.scheme}")
            scheme_options["beta"] = args.beta
        start = time.perf_counter()
        with _x64(args.x64):
            try:
                p = make_plan(
                    faces,
                    args.scheme,
                    args.levels,
                    n_vertices=len(vertices),
                    boundary=args.boundary,
                    **scheme_options,
                )
            except FaceArityError as e:
                hint = "" if args.triangulate else " (pass --triangulate to split polygons into triangles)"
                raise FaceArityError(f"{src}: {e}{hint}") from None
            except SubdivError as e:
                raise type(e)(f"{src}: {e}") from None
            planned = time.perf_counter()
            fine = np.asarray(p(vertices))
            out_faces = p.faces
        applied = time.perf_counter()
    save_mesh(dst, fine, out_faces)
    if not args.quiet:
        print(
            f"{PROG}: {src.name} ({len(vertices)} vertices, {n_faces} faces) -> {dst.name} "
            f"({len(fine)} vertices, {len(out_faces)} faces): {args.scheme}, {args.levels} "
            f"level{'s' if args.levels != 1 else ''}, {fine.dtype}, {applied - start:.2f} s "
            f"(plan {planned - start:.2f} s, apply {applied - planned:.2f} s)"
        )
    return EXIT_OK


def _levels(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def _x64(enabled: bool):
    """Float64 for the duration of the command only, so that in-process callers keep their setting."""
    if not enabled:
        return contextlib.nullcontext()
    import jax

    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64  # older jax

    return enable_x64()
