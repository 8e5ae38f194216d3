"""The figures of a run: which laps they show, and what drawing them costs to import."""

import os
import subprocess
import sys
import threading

import pytest

from flexilc.cli import main
from flexilc.plots import FIGURES, draw_run, plot_run, shown_laps


@pytest.mark.parametrize("laps, expected", [
    ([], []),
    ([1], [1]),
    ([1, 2], [1, 2]),                      # the middle (index 1) is the last: shown once
    ([1, 2, 3], [1, 2, 3]),
    (range(1, 8), [1, 4, 7]),              # index 7 // 2 = 3
    (range(1, 26), [1, 13, 25]),
    ([3, 1, 2, 2, 1, 3, 4], [1, 3, 4]),    # repeats and order do not matter
    ([1.0, 1.0, 5.0, 9.0], [1, 5, 9]),     # the lap column as trajectories.csv is parsed
])
def test_shown_laps_are_first_middle_last(laps, expected):
    assert shown_laps(laps) == expected


@pytest.fixture(scope="module")
def seven_laps(tmp_path_factory):
    out = tmp_path_factory.mktemp("plots") / "run"
    assert main(["run", "--laps", "7", "--out", str(out), "--quiet"]) == 0
    return out


def _legend(fig, axes_index=0):
    return [t.get_text() for t in fig.axes[axes_index].get_legend().get_texts()]


def test_paths_and_par_show_first_middle_last_lap(seven_laps):
    figures = draw_run(seven_laps)
    assert tuple(figures) == FIGURES
    assert _legend(figures["paths.png"]) == ["nominal path", "lap 1", "lap 4", "lap 7"]
    assert _legend(figures["par.png"]) == ["lap 1", "lap 4", "lap 7"]


def test_plot_redraws_every_figure(seven_laps):
    for name in FIGURES:
        (seven_laps / name).unlink()
    written = plot_run(seven_laps)
    assert [p.name for p in written] == list(FIGURES)
    for path in written:
        assert path.stat().st_size > 1000


def test_two_workers_write_the_same_files(seven_laps, monkeypatch):
    # workers=2 (what `flexilc run` uses) forks a child for two of the figures; the PNGs
    # must be byte for byte those of one worker
    plot_run(seven_laps)
    one = {name: (seven_laps / name).read_bytes() for name in FIGURES}
    forks, real_fork = [], os.fork
    monkeypatch.setattr(os, "fork", lambda: forks.append(1) or real_fork())
    for name in FIGURES:
        (seven_laps / name).unlink()
    plot_run(seven_laps, workers=2)
    assert {name: (seven_laps / name).read_bytes() for name in FIGURES} == one
    if threading.active_count() == 1:
        assert forks == [1]


def test_a_failing_child_leaves_no_figure_missing(seven_laps, monkeypatch):
    from matplotlib.figure import Figure

    parent, real_savefig = os.getpid(), Figure.savefig

    def savefig_failing_in_child(self, *args, **kwargs):
        if os.getpid() != parent:
            raise RuntimeError("the child cannot save")
        return real_savefig(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig_failing_in_child)
    for name in FIGURES:
        (seven_laps / name).unlink()
    plot_run(seven_laps, workers=2)
    for name in FIGURES:
        assert (seven_laps / name).stat().st_size > 1000


def test_flexilc_does_not_import_matplotlib_until_it_draws():
    # matplotlib costs about 0.3 s to import: only drawing a figure may pay for it
    code = ("import sys, flexilc, flexilc.cli, flexilc.plots, flexilc.results; "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
