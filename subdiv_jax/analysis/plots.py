"""Plots of an analysis (matplotlib, imported on use): the spectrum and the characteristic map."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import atomic_output
from .charmap import CharacteristicMap, signed_areas
from .spectrum import Analysis


def plot_spectrum(results, path=None, *, count: int = 8, ax=None):
    """Eigenvalue magnitudes against valence (or one spectrum): ``results`` is an
    :class:`Analysis` or a list of them for one scheme. Saves to ``path`` (atomically) if given;
    returns the figure."""
    import matplotlib.pyplot as plt

    results = [results] if isinstance(results, Analysis) else list(results)
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 4))
    if len(results) == 1 or results[0].valence is None:
        r = results[0]
        lam = r.eigenvalues
        ax.stem(np.arange(len(lam)), np.abs(lam))
        ax.set_xlabel("index i")
        ax.set_ylabel("|lambda_i|")
        ax.set_title(_title(r))
    else:
        xs = [r.valence for r in results]
        for i in range(count):
            ys = [abs(r.eigenvalues[i]) if i < len(r.eigenvalues) else np.nan for r in results]
            ax.plot(xs, ys, "o-", ms=3, label=f"|lambda_{i}|")
        bad = [r.valence for r in results if not r.reif]
        if bad:
            ax.plot(bad, [abs(r.eigenvalues[1]) for r in results if not r.reif], "rx", ms=9, label="Reif fails")
        ax.set_xlabel("valence")
        ax.set_ylabel("|eigenvalue|")
        ax.set_title(f"{results[0].scheme}: leading eigenvalues" + (" (boundary)" if results[0].boundary else ""))
        ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig = fig or ax.figure
    if path is not None:
        save_figure(fig, path)
    return fig


def plot_characteristic_map(result: Analysis, path=None, *, ax=None, cmap: CharacteristicMap | None = None):
    """Draw the characteristic map's refined control net (faces coloured by orientation: grey
    kept, red flipped). Saves to ``path`` (atomically) if given; returns the figure."""
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    cm = cmap or result.characteristic_map
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(5, 5))
    fig = fig or ax.figure
    if cm is None:
        ax.text(0.5, 0.5, "no real subdominant pair:\nno characteristic map", ha="center", va="center")
        ax.set_axis_off()
    elif cm.faces is None:
        ax.plot(np.arange(len(cm.points)), cm.points, ".-")
        ax.set_xlabel("refined index")
        ax.set_ylabel("eigenvector")
    else:
        areas = signed_areas(cm.points, cm.faces)
        sign = np.sign(areas.sum()) or 1.0
        colours = np.where(areas * sign > 0, "0.85", "tab:red")
        ax.add_collection(PolyCollection(cm.points[cm.faces], facecolors=colours, edgecolors="0.3", linewidths=0.3))
        ax.autoscale_view()
        ax.set_aspect("equal")
        ax.plot([0], [0], "k+")
    flags = "" if cm is None else f"regular: {'yes' if cm.regular else 'no'}, injective: {'yes' if cm.injective else 'no'}"
    ax.set_title(f"{_title(result)}\ncharacteristic map; {flags}", fontsize=9)
    if path is not None:
        save_figure(fig, path)
    return fig


def _title(r: Analysis) -> str:
    t = r.scheme + ("" if r.valence is None else f", valence {r.valence}") + (", boundary" if r.boundary else "")
    return t + "".join(f", {k}={v}" for k, v in r.options.items())


def save_figure(fig, path) -> None:
    """Write a figure to ``path`` atomically (:func:`subdiv_jax.io.atomic_output`): ``path`` is
    either the complete new file or unchanged."""
    path = Path(path)
    with atomic_output(path) as fh:
        fig.savefig(fh, format=path.suffix.lstrip(".") or "png", dpi=120, bbox_inches="tight")
