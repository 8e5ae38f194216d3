"""Issue 8, "no input gets a traceback": every bad input is a ConfigurationError naming its
cause (the key, the file, the accepted range) before the first lap, and `flexilc run` /
`flexilc plot` print it as ``flexilc: error: ...`` with exit status 2.

Most cases call :func:`load_config`, :class:`TabulatedPolar` and :func:`plot_run` directly
(milliseconds each); one test runs the command on a handful of them, and two property tests
(hypothesis) give the configuration loader any document and any bytes.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexilc.cases.awe import TabulatedPolar
from flexilc.cli import main
from flexilc.config import SCHEMA, RunConfig, config_from_dict, load_config
from flexilc.core import ConfigurationError
from flexilc.plots import FIGURES, draw_run, plot_run

FLOAT_KEYS = [f"{s}.{k}" for s, keys in SCHEMA.items() for k, (_, _, t) in keys.items()
              if t is float]


def _toml(tmp_path: Path, text: str | bytes, name: str = "run.toml") -> Path:
    path = tmp_path / name
    (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
    return path


def _raises(match: str, *args, **kwargs):
    with pytest.raises(ConfigurationError, match=match) as info:
        load_config(*args, **kwargs)
    return str(info.value)


def _polar_csv(path: Path, headings, speeds=None, header="heading_deg,speed_mps") -> Path:
    headings = list(headings)
    if speeds is None:  # the default polar's shape, any heading unit
        speeds = [10.0 * (1.0 - 0.5 * math.sin(math.radians(float(h))) ** 2) for h in headings]
    path.write_text("\n".join([header] + [f"{h},{v}" for h, v in zip(headings, speeds,
                                                                      strict=True)]) + "\n")
    return path


# ------------------------------------------------------------------ the configuration file


def test_a_binary_file_is_named_and_not_utf8(tmp_path):
    path = _toml(tmp_path, bytes(range(256)))
    message = _raises("not UTF-8", path)
    assert str(path) in message and "TOML" in message


def test_a_utf16_file_is_named_as_utf16(tmp_path):
    path = _toml(tmp_path, "[run]\nlaps = 2\n".encode("utf-16"))
    assert str(path) in _raises("UTF-16", path)


def test_a_utf8_bom_is_accepted(tmp_path):
    path = _toml(tmp_path, b"\xef\xbb\xbf[run]\nlaps = 2\n")
    assert load_config(path).laps == 2


def test_a_file_that_is_no_configuration_at_all_is_refused_unread(tmp_path):
    path = _toml(tmp_path, b"# " + b"x" * (2 << 20) + b"\n")  # 2 MB: not a configuration
    _raises("larger than", path)
    _raises("cannot read", tmp_path)  # a folder


def test_deeply_nested_toml_is_a_configuration_error(tmp_path):
    path = _toml(tmp_path, "[run]\nlaps = " + "[" * 5000 + "]" * 5000 + "\n")
    _raises("nested", path)


def test_a_key_outside_any_section_is_called_a_key(tmp_path):
    message = _raises("outside any section", _toml(tmp_path, "laps = 3\n"))
    assert "laps" in message and "[run]" in message
    assert "[path], [plant], [ilc], [constraints], [control], [run], [disturbance]" in message
    assert "unknown configuration section" not in message


def test_a_key_in_the_wrong_section_names_its_section(tmp_path):
    message = _raises(r"ilc\.laps", _toml(tmp_path, "[ilc]\nlaps = 3\n"))
    assert "[run]" in message


@pytest.mark.parametrize("ds", ["1e-7", "1e-9", "1e-300", "5e-324", "1e-6", "5e-6"])
def test_a_path_grid_too_fine_for_memory_is_refused(ds):
    message = _raises(r"ilc\.ds", overrides=[f"ilc.ds={ds}"])
    assert "at most 100,000" in message and "GB" in message


def test_the_finest_allowed_grid_loads():
    assert load_config(overrides=["ilc.ds=1e-5", "ilc.waypoints=[0.25, 0.5, 0.75, 1]"]) \
        .ilc.n_steps == 100_000


def test_ds_must_still_divide_one():
    _raises(r"ilc\.ds.*divide 1", overrides=["ilc.ds=0.003"])


@pytest.mark.parametrize("waypoints, match", [
    ("[0.5, 0.5]", "strictly increasing"),
    ("[0.75, 0.25]", "strictly increasing"),
    ("[0.25, 0.5, 1.0, 0.75]", "strictly increasing"),
    ("[0.0, 0.5]", r"\(0, 1\]"),
    ("[0.5, 1.25]", r"\(0, 1\]"),
    ("[0.333]", "not on the path grid"),
    ("[nan]", "finite"),
])
def test_waypoints_increase_inside_one_lap_on_the_grid(waypoints, match):
    message = _raises(match, overrides=[f"ilc.waypoints={waypoints}"])
    assert "ilc.waypoints" in message


@pytest.mark.parametrize("item", ["ilc.tol_x_m=0", "ilc.tol_y_m=0", "ilc.tol_x_m=0.01",
                                  "ilc.tol_y_m=0.005"])
def test_box_tolerances_are_positive_and_wider_than_the_margin(item):
    key = item.split("=")[0]
    message = _raises(re.escape(key), overrides=[item])
    assert "positive" in message or "larger than" in message
    assert "waypoint_margin_m" in message


def test_the_input_change_limit_is_positive():
    message = _raises(r"ilc\.du_lim_deg", overrides=["ilc.du_lim_deg=0"])
    assert "positive" in message


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "-1.0"])
@pytest.mark.parametrize("key", FLOAT_KEYS)
def test_every_number_rejects_nan_inf_and_negatives(key, value):
    _raises(re.escape(key), overrides=[f"{key}={value}"])


@pytest.mark.parametrize("item, key", [("run.laps=0", "run.laps"), ("run.laps=-3", "run.laps"),
                                       ("ilc.final_heading_tol_deg=400",
                                        "ilc.final_heading_tol_deg"),
                                       ("plant.vmax_mps=1e400", "plant.vmax_mps")])
def test_other_ranges(item, key):
    _raises(re.escape(key), overrides=[item])


@pytest.mark.parametrize("items", [["control.max_lap_time_s=1e9"], ["control.dt_s=1e-7"]])
def test_a_lap_too_long_for_memory_is_refused(items):
    message = _raises(r"control\.(dt_s|max_lap_time_s)", overrides=items)
    assert "at most 1,000,000" in message


def test_config_from_dict_refuses_numbers_beyond_floating_point():
    with pytest.raises(ConfigurationError, match=r"plant\.vmax_mps"):
        config_from_dict({"plant": {"vmax_mps": 10**400}})
    with pytest.raises(ConfigurationError, match=r"ilc\.waypoints"):
        config_from_dict({"ilc": {"waypoints": [10**400]}})


# ------------------------------------------------------------------ the polar table


def test_a_nan_heading_names_its_line(tmp_path):
    csv = _polar_csv(tmp_path / "p.csv", ["0", "90", "nan", "270"] + list(range(10, 80, 10)))
    with pytest.raises(ConfigurationError, match="line 4") as info:
        TabulatedPolar.from_csv(csv)
    assert str(csv) in str(info.value) and "heading_deg" in str(info.value)
    with pytest.raises(ConfigurationError, match="finite"):
        TabulatedPolar([0.0, 90.0, math.inf, 270.0], [1.0, 1.0, 1.0, 1.0])


def test_headings_in_radians_are_named(tmp_path):
    csv = _polar_csv(tmp_path / "p.csv", np.linspace(0.0, 2 * math.pi, 73)[:-1])
    with pytest.raises(ConfigurationError, match="radians") as info:
        TabulatedPolar.from_csv(csv)
    assert "heading_deg" in str(info.value) and str(csv) in str(info.value)
    with pytest.raises(ConfigurationError, match="radians"):  # -pi..pi as well
        TabulatedPolar(np.linspace(-math.pi, math.pi, 36, endpoint=False), np.ones(36))


def test_headings_must_cover_the_circle(tmp_path):
    csv = _polar_csv(tmp_path / "p.csv", range(0, 185, 5))  # half a turn
    with pytest.raises(ConfigurationError, match="gap of 180 deg") as info:
        TabulatedPolar.from_csv(csv)
    assert "90 deg" in str(info.value)
    TabulatedPolar([0, 90, 180, 270], [10, 5, 10, 5])  # 4 rows a quarter turn apart: enough


def test_a_spline_through_the_table_must_stay_positive():
    with pytest.raises(ConfigurationError, match="positive"):
        TabulatedPolar([0, 10, 90, 180, 270], [20.0, 0.2, 20.0, 20.0, 20.0])


@pytest.mark.parametrize("content, match", [
    (bytes(range(256)), "not UTF-8"),
    (b"heading_deg,speed_mps\n0,1\n90\n180,1\n270,1\n", "line 3"),
    (b"heading_deg,speed_mps\n0,1\n90,\x001\n", "line 3|NUL"),
])
def test_unreadable_polar_files_are_named(tmp_path, content, match):
    csv = tmp_path / "p.csv"
    csv.write_bytes(content)
    with pytest.raises(ConfigurationError, match=match) as info:
        TabulatedPolar.from_csv(csv)
    assert str(csv) in str(info.value)


def test_a_polar_csv_with_a_bom_is_read(tmp_path):
    csv = tmp_path / "p.csv"
    csv.write_bytes(b"\xef\xbb\xbfheading_deg,speed_mps\n0,10\n90,5\n180,10\n270,5\n")
    assert TabulatedPolar.from_csv(csv).speed(0.0) == pytest.approx(10.0)


def test_relative_polar_paths_follow_the_config_file(tmp_path, monkeypatch):
    folder = tmp_path / "case"
    folder.mkdir()
    table = _polar_csv(folder / "polar.csv", range(0, 360, 10))
    config_file = _toml(folder, "[plant]\npolar_csv = 'polar.csv'\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    config = load_config(config_file)
    recorded = Path(config.params.polar_csv)
    assert recorded.is_absolute() and recorded.resolve() == table.resolve()
    assert f"polar_csv = \"{recorded}\"" in config.to_toml()  # absolute in config.toml
    # --set stays relative to the working directory
    message = _raises(r"plant\.polar_csv", config_file, ["plant.polar_csv=polar.csv"])
    assert str(elsewhere / "polar.csv") in message
    monkeypatch.chdir(folder)
    given = load_config(overrides=["plant.polar_csv=polar.csv"]).params.polar_csv
    assert Path(given).is_absolute() and Path(given).resolve() == table.resolve()


def test_a_bad_polar_is_refused_by_the_configuration(tmp_path):
    csv = _polar_csv(tmp_path / "p.csv", np.linspace(0.0, 6.0, 40))
    message = _raises(r"plant\.polar_csv", overrides=[f"plant.polar_csv='{csv}'"])
    assert "radians" in message
    _raises(r"plant\.polar_csv.*cannot read", overrides=["plant.polar_csv='nope.csv'"])


# ------------------------------------------------------------------ flexilc plot


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("bad_input") / "run"
    assert main(["run", "--laps", "3", "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture
def copy(run_dir, tmp_path):
    def make(name="run"):
        target = tmp_path / name
        shutil.copytree(run_dir, target)
        for figure in FIGURES:
            (target / figure).unlink()
        return target
    return make


def _cut(path: Path, keep: int) -> None:
    path.write_bytes(path.read_bytes()[:keep])


def _plot_raises(match, folder):
    with pytest.raises(ConfigurationError, match=match) as info:
        plot_run(folder)
    return str(info.value)


def test_plot_a_missing_folder(tmp_path):
    assert str(tmp_path / "nope") in _plot_raises("does not exist", tmp_path / "nope")


def test_plot_an_empty_folder(tmp_path):
    message = _plot_raises("run directory", tmp_path)
    assert "config.toml" in message and "laps.csv" in message


def test_plot_a_file(tmp_path):
    (tmp_path / "laps.csv").write_text("lap\n")
    _plot_raises("not a directory", tmp_path / "laps.csv")


@pytest.mark.parametrize("content, match", [(b"", "empty"),
                                            (None, "no lap rows")])
def test_plot_laps_without_laps(copy, content, match):
    folder = copy()
    laps = folder / "laps.csv"
    laps.write_bytes(content if content is not None else laps.read_bytes().split(b"\n")[0]
                     + b"\n")
    assert str(laps) in _plot_raises(match, folder)


@pytest.mark.parametrize("cut", [-1, -7, -40, -81])
def test_plot_a_trajectory_cut_mid_row_warns_and_leaves_the_lap_out(copy, cut):
    # a run killed while writing its last lap leaves this (flexilc run streams each lap:
    # trajectories.csv first, laps.csv last): the figures show the whole laps
    folder = copy()
    traj = folder / "trajectories.csv"
    lines = traj.read_text().splitlines()
    _cut(traj, traj.stat().st_size + cut)
    with pytest.warns(UserWarning) as record:
        figures = draw_run(folder)
    messages = " | ".join(str(w.message) for w in record)
    assert str(traj) in messages
    assert f"line {len(lines)} is incomplete" in messages
    assert f"last whole row is line {len(lines) - 1}" in messages
    assert "leave lap 3 out" in messages
    assert _legend(figures["paths.png"]) == ["nominal path", "lap 1", "lap 2"]
    assert list(figures["ear.png"].axes[0].lines[0].get_xdata()) == [1, 2, 3]


def test_plot_a_trajectory_cut_between_rows_leaves_the_short_lap_out(copy):
    folder = copy()
    traj = folder / "trajectories.csv"
    lines = traj.read_text().splitlines()
    traj.write_text("\n".join(lines[:-200]) + "\n")  # 1 s short of lap 3's end
    with pytest.warns(UserWarning, match=r"trajectories\.csv ends in lap 3, whose rows stop"):
        figures = draw_run(folder)
    assert _legend(figures["par.png"]) == ["lap 1", "lap 2"]


def test_plot_a_lap_flown_but_not_listed_is_left_out(copy):
    folder = copy()
    laps = folder / "laps.csv"
    laps.write_text("\n".join(laps.read_text().splitlines()[:-1]) + "\n")  # lap 3 not listed
    with pytest.warns(UserWarning, match=r"ends in lap 3, which laps\.csv .* does not list"):
        figures = draw_run(folder)
    assert _legend(figures["par.png"]) == ["lap 1", "lap 2"]


def _legend(fig, axes_index=0):
    return [t.get_text() for t in fig.axes[axes_index].get_legend().get_texts()]


def test_plot_a_binary_config(copy):
    folder = copy()
    (folder / "config.toml").write_bytes(bytes(range(256)))
    message = _plot_raises("not UTF-8", folder)
    assert str(folder / "config.toml") in message


def test_plot_a_config_without_a_key(copy):
    folder = copy()
    config = folder / "config.toml"
    config.write_text(config.read_text().replace("wind_mps", "wind"))
    assert "plant.wind_mps" in _plot_raises(re.escape(str(config)), folder)


def test_plot_laps_cut_at_a_row_warns_and_draws_what_is_whole(copy):
    folder = copy()
    laps = folder / "laps.csv"
    traj = folder / "trajectories.csv"
    traj.write_text(traj.read_text() + "".join(  # a lap 4 (lap 3 again), so laps 1-3 are whole
        line.replace("3,", "4,", 1) + "\n" for line in traj.read_text().splitlines()
        if line.startswith("3,")))
    laps.write_text("\n".join(laps.read_text().splitlines()[:3]) + "\n")  # laps 1, 2 of 4
    with pytest.warns(UserWarning) as record:
        written = plot_run(folder)
    messages = " | ".join(str(w.message) for w in record)
    assert f"{laps} ends at lap 2 (line 3, its last whole row) but {traj} holds laps up to " \
        f"3" in messages
    assert "leave lap 4 out" in messages  # lap 4: not listed, so perhaps not whole
    assert [p.name for p in written] == list(FIGURES) and all(p.exists() for p in written)
    with pytest.warns(UserWarning):
        figures = draw_run(folder)
    assert list(figures["ear.png"].axes[0].lines[0].get_xdata()) == [1, 2]
    assert _legend(figures["paths.png"]) == ["nominal path", "lap 1", "lap 2", "lap 3"]


def test_plot_laps_cut_mid_row_warns(copy):
    folder = copy()
    laps = folder / "laps.csv"
    _cut(laps, len(laps.read_bytes()) - 30)
    with pytest.warns(UserWarning) as record:
        figures = draw_run(folder)
    messages = " | ".join(str(w.message) for w in record)
    assert f"{laps} is cut off mid-row: line 4 is incomplete" in messages
    assert "up to line 3 (lap 2, its last whole row)" in messages
    assert "leave lap 3 out" in messages
    assert list(figures["ear.png"].axes[0].lines[0].get_xdata()) == [1, 2]


def test_plot_iterations_cut_mid_row_warns(copy):
    folder = copy()
    iterations = folder / "iterations.csv"
    lines = iterations.read_text().splitlines()
    _cut(iterations, len(iterations.read_bytes()) - 5)
    with pytest.warns(UserWarning, match=rf"iterations\.csv.*line {len(lines) - 1}"):
        written = plot_run(folder)
    assert all(p.exists() for p in written)


def test_plot_a_whole_run_says_nothing(run_dir):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        draw_run(run_dir)


# ------------------------------------------------------------------ the command


def test_the_command_names_each_cause_without_a_traceback(tmp_path, run_dir):
    """A handful of the cases above through ``python -m flexilc``: exit 2, the cause on
    stderr, no traceback, nothing written; a folder cut short is plotted with a warning
    (exit 0). The processes run in parallel (~1 s each)."""
    binary = _toml(tmp_path, bytes(range(256)), "binary.toml")
    top = _toml(tmp_path, "laps = 3\n", "top.toml")
    radians = _polar_csv(tmp_path / "radians.csv", np.linspace(0.0, 6.28, 60))
    no_laps, killed = tmp_path / "no_laps", tmp_path / "killed"
    shutil.copytree(run_dir, no_laps)
    (no_laps / "laps.csv").write_text((no_laps / "laps.csv").read_text().split("\n")[0] + "\n")
    shutil.copytree(run_dir, killed)
    _cut(killed / "trajectories.csv", (killed / "trajectories.csv").stat().st_size - 9)
    out = ["--laps", "2", "--quiet", "--out", str(tmp_path / "out")]
    cases = [
        (["run", str(binary)] + out, ["binary.toml", "not UTF-8"]),
        (["run", str(top)] + out, ["outside any section", "[run]"]),
        (["run", "--set", "ilc.ds=1e-7"] + out, ["ilc.ds", "at most 100,000"]),
        (["run", "--set", "ilc.waypoints=[0.75, 0.25]"] + out, ["ilc.waypoints", "increasing"]),
        (["run", "--set", "ilc.tol_x_m=0"] + out, ["ilc.tol_x_m", "waypoint_margin_m"]),
        (["run", "--set", f"plant.polar_csv='{radians}'"] + out, ["plant.polar_csv", "radians"]),
        (["plot", str(tmp_path / "nope")], ["nope", "does not exist"]),
        (["plot", str(no_laps)], ["laps.csv", "no lap rows"]),
        (["plot", str(killed)], ["trajectories.csv", "cut off mid-row", "leave lap 3 out"]),
    ]
    procs = [subprocess.Popen([sys.executable, "-m", "flexilc", *args], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for args, _ in cases]
    for (args, causes), proc in zip(cases, procs, strict=True):
        _, err = proc.communicate(timeout=120)
        assert "Traceback" not in err, (args, err)
        if args[-1] == str(killed):  # plotted, with a warning
            assert proc.returncode == 0, (args, err)
        else:
            assert proc.returncode == 2, (args, err)
            assert err.startswith("flexilc: error: "), (args, err)
        for cause in causes:
            assert cause in err, (args, cause, err)
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ any document at all

_WORDS = ["figure8", "ellipse", "midpoint", "node", "linear", "zoh", "previous", "nominal",
          "predicted", "adjoint", "full", "discrete", "continuous", ""]
_VALUES = st.one_of(
    st.booleans(), st.none(), st.integers(), st.integers(-2**80, 2**80),
    st.floats(), st.floats(0.0, 1.0), st.floats(0.0, 200.0), st.sampled_from(
        [0.005, 0.25, 0.5, 1.0, 0.01, 1e-5, 1e-7, 25.0, 120.0]),
    st.text(max_size=8), st.sampled_from(_WORDS),
    st.lists(st.one_of(st.floats(), st.integers(), st.text(max_size=2)), max_size=5),
    st.lists(st.sampled_from([0.25, 0.5, 0.75, 1.0, 0.1, 0.0]), max_size=5),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2), st.datetimes(),
)
_KEYS = [(s, k) for s, keys in SCHEMA.items() for k in keys] + [
    ("ilc", "laps"), ("kite", "width_m"), ("run", "")]


_DEFAULTS = tomllib.loads(RunConfig().to_toml())


@st.composite
def _documents(draw):
    """Schema keys (and a few wrong ones) with, each, mostly its default (a float one scaled
    by 0.5-2) and otherwise any value: about one document in ten loads."""
    document: dict = {}
    for section, key in draw(st.lists(st.sampled_from(_KEYS), max_size=8)):
        value = draw(_VALUES)
        if key in _DEFAULTS.get(section, {}) and draw(st.integers(0, 9)) < 7:
            value = _DEFAULTS[section][key]
            if isinstance(value, float) and draw(st.booleans()):
                value *= draw(st.floats(0.5, 2.0))
        document.setdefault(section, {})[key] = value
    if draw(st.integers(0, 9)) == 0:  # a key outside any section, or a section not a table
        document[draw(st.sampled_from(["laps", "run", "ds", "x"]))] = draw(_VALUES)
    return document


_OVERRIDES = st.lists(st.one_of(
    st.builds("{0[0]}.{0[1]}={1}".format, st.sampled_from(_KEYS), st.one_of(
        st.text(max_size=10), st.sampled_from(["1", "0", "nan", "-inf", "[0.5]", "'x'", "1e-7",
                                               "continuous", "[[[", "{a=1}"]))),
    st.text(max_size=20)), max_size=2)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_documents(), _OVERRIDES)
def test_any_document_loads_or_is_a_configuration_error(document, overrides):
    try:
        config = config_from_dict(document, overrides=overrides)
    except ConfigurationError as error:
        assert str(error)
    else:
        assert isinstance(config, RunConfig)
        assert 4 <= config.ilc.n_steps <= 100_000 and config.laps >= 1
        assert all(math.isfinite(v) for v in (config.params.ds, config.convergence_tol))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_any_bytes_load_or_are_a_configuration_error(data):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "c.toml"
        path.write_bytes(data)
        try:
            load_config(path)
        except ConfigurationError:
            pass
