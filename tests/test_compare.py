"""``flexilc compare``: the table's interface, its numbers against the run folders, the orders
that must hold, and the bound (on a coarse grid, where casadi is installed)."""

import csv
import json
import math

import pytest

from flexilc.cli import main
from flexilc.compare import COLUMNS, Bound, compare_methods, method_overrides, read_laps
from flexilc.core import ConfigurationError

LAPS = 4
BOUND_GRID = 20  # a coarse grid for the bound (seconds); its grid error says how coarse


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    rows = compare_methods(None, out, laps=LAPS, bound_grid=BOUND_GRID)
    return out, rows


def test_compare_csv_has_exactly_the_columns_and_a_row_per_method_and_mode(compared):
    out, rows = compared
    with open(out / "compare.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
        handle.seek(0)
        assert handle.readline().strip().split(",") == list(COLUMNS)
    expected = {(m, mode) for m in method_overrides() for mode in ("discrete", "continuous")}
    assert {(r["method"], r["mode"]) for r in table} == expected and len(table) == len(expected)
    assert (out / "compare.png").stat().st_size > 10_000
    for r in table:  # every number from the run's own laps.csv, recomputed here
        laps = read_laps(out / "runs" / f"{r['method']}-{r['mode']}" / "laps.csv")
        assert int(r["laps"]) == LAPS == len(laps["ear"])
        assert float(r["ear_first"]) == pytest.approx(laps["ear"][0], rel=1e-5)
        assert float(r["ear_last"]) == pytest.approx(laps["ear"][-1], rel=1e-5)
        assert float(r["lap_time_last_s"]) == pytest.approx(laps["lap_time_s"][-1], rel=1e-5)
        assert float(r["worst_waypoint_miss_m"]) == pytest.approx(
            max(laps["max_waypoint_miss_m"]), rel=1e-5)
        assert (r["boxes_kept_all_laps"] == "True") == all(
            w == 4 for w in laps["waypoints_inside"])
        assert r["constraints"] == "default"
        # lap 1 is the same plain-pursuit lap for every method
        assert float(r["ear_first"]) == pytest.approx(12.953, abs=1e-3)
    fixed = [r for r in table if r["method"] == "fixed_time"]
    assert all(float(r["lap_time_last_s"]) == pytest.approx(float(r["lap_time_first_s"]))
               for r in fixed)  # a fixed-time lap lasts lap 1's time


def test_a_missing_bound_is_reported_missing_with_its_reason(compared):
    out, _ = compared
    document = json.loads((out / "compare.json").read_text())
    with open(out / "compare.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    for mode, bound in document["bounds"].items():
        if bound["ear"] is None:
            assert bound["reason"]
            assert all(r["bound_ear"] == "" and r["bound_fraction_last"] == ""
                       for r in table if r["mode"] == mode)


def test_learning_never_ends_below_feedback_only(compared):
    out, rows = compared
    checks = json.loads((out / "compare.json").read_text())["checks"]
    for mode in ("discrete", "continuous"):
        assert checks[mode]["learning_not_below_feedback_only"] is True
        feedback = next(r for r in rows if r.values["method"] == "feedback_only"
                        and r.values["mode"] == mode)
        for r in rows:
            if r.values["mode"] == mode and r.values["method"] != "feedback_only":
                assert r.values["ear_last"] > feedback.values["ear_last"]


def test_bound_fraction_is_computed_from_the_bound(tmp_path):
    # a stand-in bound (test only: compare never invents one) to check the arithmetic
    def bound(config, mode, grid_n):
        return Bound(13.5, 0.01, "", {"grid_n": grid_n})

    rows = compare_methods(None, tmp_path, laps=3, modes=("discrete",),
                           methods=("flexible_time",), bound=bound, bound_grid=40)
    values, ears = rows[0].values, rows[0].ears
    fractions = [(e - ears[0]) / (13.5 - ears[0]) for e in ears]
    assert values["bound_fraction_last"] == pytest.approx(fractions[-1])
    assert math.isnan(values["bound_fraction_at_10"])  # fewer than 10 laps
    reached = [i + 1 for i, f in enumerate(fractions) if f >= 0.9]
    assert values["laps_to_90pct_bound"] == (reached[0] if reached else "")
    checks = json.loads((tmp_path / "compare.json").read_text())["checks"]["discrete"]
    assert checks["laps_above_bound"] == [["flexible_time", i + 1, e] for i, e in
                                          enumerate(ears) if e > 13.51]


def test_best_ear_bound_on_a_coarse_grid_holds_over_every_lap(compared):
    pytest.importorskip("casadi", reason="the bound needs casadi (pip install "
                                         "'flexilc[optimal]')")
    out, rows = compared
    bounds = json.loads((out / "compare.json").read_text())["bounds"]
    if any(b["ear"] is None for b in bounds.values()):
        pytest.skip("bound not computed: " + "; ".join(b["reason"] for b in bounds.values()))
    checks = json.loads((out / "compare.json").read_text())["checks"]
    for mode, check in checks.items():
        assert check["laps_above_bound"] == [], mode


def test_compare_command(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["compare", "--laps", "2", "--mode", "discrete", "--out", str(out),
                 "--bound-grid", "12"]) == 0
    assert "compare.csv" in capsys.readouterr().out
    with pytest.raises(ConfigurationError, match="already holds a comparison"):
        compare_methods(None, out, laps=2, modes=("discrete",))
    assert main(["compare", "--laps", "2", "--mode", "discrete", "--out", str(out),
                 "--overwrite", "--set", "ilc.du_lim_deg=-1"]) == 2
    assert "ilc.du_lim_deg" in capsys.readouterr().err


def test_compare_names_an_unknown_method_or_mode(tmp_path):
    with pytest.raises(ConfigurationError, match="unknown method"):
        compare_methods(None, tmp_path, laps=2, methods=("faster_ilc",))
    with pytest.raises(ConfigurationError, match="modes must be among"):
        compare_methods(None, tmp_path, laps=2, modes=("batch",))
