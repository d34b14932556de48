"""Labelled pictures for people: panels with titles and a colour bar, written as PNG.

The ``--preview`` and ``--residuals`` pictures of the command line. matplotlib lays them out
(titles, colour bars, tick labels: nothing here re-implements text or layout); it is imported
when a picture is written, through its object-oriented API (a ``Figure`` on an Agg canvas), so
no pyplot state or interactive backend is touched. The bytes go through :func:`atomic_write`.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np

from invlight.color import linear_to_srgb
from invlight.errors import InvlightError, describe_shape
from invlight.io._files import atomic_write

__all__ = ["labelled_panels_figure", "signed_panels_figure", "write_labelled_panels", "write_signed_panels"]

_DPI = 100


def _figure(width: float, height: float):
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:  # pragma: no cover - matplotlib is a declared dependency
        raise InvlightError("labelled pictures (--preview, --residuals .png) need matplotlib: "
                            "pip install matplotlib") from None
    figure = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _save(figure, path) -> Path:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=_DPI)
    return atomic_write(path, buffer.getvalue())


def _check_panels(panels, titles, channels: int | None = 3) -> list[np.ndarray]:
    arrays = [np.asarray(panel, np.float64) for panel in panels]
    if not arrays or len(arrays) != len(titles):
        raise InvlightError(f"give one title per panel; got {len(arrays)} panels and {len(titles)} titles")
    for array in arrays:
        if array.ndim != 3 or (channels is not None and array.shape[-1] != channels):
            raise InvlightError(f"a panel must be (H, W, {channels}); got {describe_shape(array.shape)}")
    return arrays


def write_labelled_panels(path, panels: Sequence, *, titles: Sequence[str], title: str,
                          value_label: str, white: float | None = None) -> Path:
    """Write :func:`labelled_panels_figure` to ``path`` (a ``.png``, atomically); returns the Path."""
    return _save(labelled_panels_figure(panels, titles=titles, title=title, value_label=value_label,
                                        white=white), path)


def labelled_panels_figure(panels: Sequence, *, titles: Sequence[str], title: str, value_label: str,
                           white: float | None = None):
    """Linear RGB images side by side, titled, with a colour bar from 0 to ``white``.

    Each channel is shown as ``linear_to_srgb(value / white)`` (clipped at 1): the colour bar,
    a grey ramp encoded the same way, reads any channel's brightness as a linear value.

    Parameters
    ----------
    panels : sequence of (H, W, 3) float
        Linear values; NaN and Inf are shown black.
    titles : sequence of str
        One per panel.
    title : str
        Above all panels.
    value_label : str
        What the colour bar measures (e.g. "radiance of a white sphere, linear").
    white : float, optional
        The linear value shown white; default the 99.5th percentile of the finite values
        (at least the smallest positive float).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap, Normalize

    arrays = _check_panels(panels, titles)
    values = np.concatenate([a[np.isfinite(a)] for a in arrays])
    if white is None:
        white = float(np.percentile(values, 99.5)) if values.size else 1.0
    white = max(float(white), 1e-30)
    width = sum(a.shape[1] / a.shape[0] for a in arrays)
    figure = _figure(1.0 + 2.6 * width, 3.2)
    axes = figure.subplots(1, len(arrays), squeeze=False)[0]
    for axis, array, name in zip(axes, arrays, titles):
        shown = np.asarray(linear_to_srgb(np.clip(np.nan_to_num(array / white, nan=0.0, posinf=1.0, neginf=0.0), 0, 1)))
        axis.imshow(shown, interpolation="nearest")
        axis.set_title(name, fontsize=9)
        axis.set_xticks([])
        axis.set_yticks([])
    ramp = ListedColormap(np.repeat(np.asarray(linear_to_srgb(np.linspace(0, 1, 256)))[:, None], 3, axis=1))
    bar = figure.colorbar(ScalarMappable(Normalize(0.0, white), ramp), ax=list(axes), shrink=0.85)
    bar.set_label(value_label, fontsize=8)
    figure.suptitle(title, fontsize=10)
    return figure


def write_signed_panels(path, panels: Sequence, *, titles: Sequence[str], title: str,
                        value_label: str, spread: float, channel_names: Sequence[str] = ("R", "G", "B")) -> Path:
    """Write :func:`signed_panels_figure` to ``path`` (a ``.png``, atomically); returns the Path."""
    return _save(signed_panels_figure(panels, titles=titles, title=title, value_label=value_label,
                                      spread=spread, channel_names=channel_names), path)


def signed_panels_figure(panels: Sequence, *, titles: Sequence[str], title: str, value_label: str,
                         spread: float, channel_names: Sequence[str] = ("R", "G", "B")):
    """Signed values (residuals) per channel and panel in a diverging colour map, ±``spread``.

    One row per channel, one column per panel; blue is negative, red positive, white 0, and
    values beyond ±``spread`` are shown at the ends of the colour bar.

    Parameters
    ----------
    panels : sequence of (H, W, C) float
    titles : sequence of str
        One per panel (the column headings).
    title : str
    value_label : str
        What the colour bar measures.
    spread : float
        The value at either end of the colour bar (> 0).
    channel_names : sequence of str
        The row labels, one per channel.

    Returns
    -------
    matplotlib.figure.Figure
    """
    arrays = _check_panels(panels, titles, channels=None)
    channels = arrays[0].shape[-1]
    if len(channel_names) < channels:
        raise InvlightError(f"give a name for each of the {channels} channels; got {list(channel_names)}")
    spread = float(spread)
    if not (np.isfinite(spread) and spread > 0):
        raise InvlightError(f"spread must be a positive number; got {spread}")
    aspect = arrays[0].shape[1] / arrays[0].shape[0]
    figure = _figure(1.2 + 1.9 * aspect * len(arrays), 0.6 + 1.8 * channels)
    axes = figure.subplots(channels, len(arrays), squeeze=False)
    image = None
    for column, (array, name) in enumerate(zip(arrays, titles)):
        for row in range(channels):
            axis = axes[row, column]
            image = axis.imshow(np.nan_to_num(array[..., row]), cmap="RdBu_r", vmin=-spread, vmax=spread,
                                interpolation="nearest")
            axis.set_xticks([])
            axis.set_yticks([])
            if row == 0:
                axis.set_title(name, fontsize=8)
            if column == 0:
                axis.set_ylabel(channel_names[row], fontsize=9)
    bar = figure.colorbar(image, ax=axes.ravel().tolist(), shrink=0.85, extend="both")
    bar.set_label(value_label, fontsize=8)
    figure.suptitle(title, fontsize=10)
    return figure
