"""response.png of a study: the learned EAR gain against each swept key.

One panel a swept key (a study that sweeps nothing but seeds: one panel against the seed).
For a [grid] key, each combination of the other grid keys is a line through the mean gain
at each value of the key, with a bar from the smallest to the largest gain there: the
spread over the seeds (and over the random samples, if any). A [random] key is a scatter of
every case, coloured by seed. Cases that completed no lap have no gain and are left out
(counted in the panel's title). matplotlib is imported when the figure is drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from .spec import Study

__all__ = ["ResponseSeries", "response_series", "plot_response"]

_GAIN = "ear_gain_pct"


@dataclass(frozen=True)
class ResponseSeries:
    """One line (or scatter) of a response panel.

    Attributes
    ----------
    label : str
        The values of the other grid keys ('' when there are none).
    x : list
        The key's values (grid order), or every case's value (scatter).
    mean, low, high : list of float
        The mean, smallest and largest gain at each x (equal for a scatter).
    count : list of int
        Cases with a gain at each x.
    seeds : list of int
        Scatter only: each point's seed (empty for a line).
    """

    label: str
    x: list
    mean: list
    low: list
    high: list
    count: list
    seeds: list


def response_series(rows: list[dict], study: Study, key: str) -> list[ResponseSeries]:
    """The data of the panel of ``key``.

    Parameters
    ----------
    rows : list of dict
        The study's results rows (:func:`~flexilc.study.table.result_row`).
    study : Study
        The study (which keys are grid keys, and their values' order).
    key : str
        A swept key, or 'seed'.

    Returns
    -------
    list of ResponseSeries
        A line per combination of the other grid keys (in the order they first occur), or
        one scatter for a [random] key.
    """
    rows = [r for r in rows if isinstance(r[_GAIN], float) and math.isfinite(r[_GAIN])]
    if key in study.random_ranges:
        return [ResponseSeries("", [r[key] for r in rows], [r[_GAIN] for r in rows],
                               [r[_GAIN] for r in rows], [r[_GAIN] for r in rows],
                               [1] * len(rows), [r["seed"] for r in rows])]
    values = list(study.grid[key]) if key in study.grid else sorted({r[key] for r in rows})
    others = [k for k in study.grid if k != key]
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(_hashable(row[k]) for k in others), []).append(row)
    series = []
    for group_key, members in groups.items():
        label = ", ".join(f"{k} = {_text(v)}" for k, v in zip(others, group_key, strict=True))
        x, mean, low, high, count = [], [], [], [], []
        for value in values:
            gains = [r[_GAIN] for r in members if _hashable(r[key]) == _hashable(value)]
            if gains:
                x.append(value)
                mean.append(sum(gains) / len(gains))
                low.append(min(gains))
                high.append(max(gains))
                count.append(len(gains))
        series.append(ResponseSeries(label, x, mean, low, high, count, []))
    return series


def _hashable(value):
    return tuple(value) if isinstance(value, list | tuple) else value


def _text(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(_hashable(value))


def plot_response(rows: list[dict], study: Study, path: str | Path) -> Path:
    """Draw response.png: the gain against each swept key (module docstring).

    Parameters
    ----------
    rows : list of dict
        The study's results rows.
    study : Study
        The study.
    path : str or Path
        The PNG to write.

    Returns
    -------
    Path
        ``path``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    keys = list(study.swept_keys) or ["seed"]
    figure = Figure(figsize=(4.4 * len(keys), 3.6), dpi=110, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(keys), squeeze=False)[0]
    missing = sum(not (isinstance(r[_GAIN], float) and math.isfinite(r[_GAIN])) for r in rows)
    for ax, key in zip(axes, keys, strict=True):
        numeric = all(isinstance(r[key], int | float) and not isinstance(r[key], bool)
                      for r in rows)
        categories = ([] if numeric else
                      [_text(v) for v in (study.grid.get(key) or
                                          dict.fromkeys(_hashable(r[key]) for r in rows))])
        for series in response_series(rows, study, key):
            x = (series.x if numeric else [categories.index(_text(v)) for v in series.x])
            if series.seeds:  # a random key: every case
                points = ax.scatter(x, series.mean, c=series.seeds, s=14, cmap="viridis")
                if len(set(series.seeds)) > 1:
                    figure.colorbar(points, ax=ax, label="seed")
                continue
            # the mean of equal gains can round a hair past them: no negative bar
            below = [max(m - lo, 0.0) for m, lo in zip(series.mean, series.low, strict=True)]
            above = [max(hi - m, 0.0) for m, hi in zip(series.mean, series.high, strict=True)]
            ax.errorbar(x, series.mean, yerr=[below, above], marker="o", capsize=3,
                        label=series.label or None)
        if not numeric:
            ax.set_xticks(range(len(categories)), categories)
        ax.set_xlabel(key)
        ax.set_ylabel("EAR gain, last lap over first (%)")
        ax.grid(alpha=0.3)
        labels = ax.get_legend_handles_labels()[1]
        if labels and len(labels) <= 8:
            ax.legend(fontsize=7)
    spread = "bars: min-max over seeds" if study.seeds and len(study.seeds) > 1 else ""
    if study.random_ranges and study.grid:
        spread = "bars: min-max over seeds and random samples"
    title = f"{len(rows)} cases" + (f", {missing} without a gain (failed)" if missing else "")
    figure.suptitle(title + (f"; {spread}" if spread else ""), fontsize=9)
    path = Path(path)
    figure.savefig(path)
    return path
