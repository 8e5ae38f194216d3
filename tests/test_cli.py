"""Configuration validation, the command line, and the result files' interface."""

import csv
import importlib.metadata
import json

import pytest

import flexilc
from flexilc.cli import main
from flexilc.config import load_config
from flexilc.core import ConfigurationError
from flexilc.results import ITERATION_COLUMNS, LAPS_COLUMNS, TRAJECTORY_COLUMNS


def test_defaults_are_table_one():
    config = load_config()
    p = config.params
    assert (p.width_m, p.height_m, p.vmax_mps, p.tau_v_s, p.tau_psi_s) == (50, 15, 10, 1, 0.1)
    assert p.waypoints == (0.25, 0.5, 0.75, 1.0) and p.du_lim_deg == 1 and p.ds == 0.005
    assert (config.laps, config.mode) == (25, "discrete")


def test_unknown_key_and_section_are_named(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[ilc]\ntol_z_m = 0.3\n")
    with pytest.raises(ConfigurationError, match=r"ilc\.tol_z_m"):
        load_config(bad)
    bad.write_text("[kite]\nwidth_m = 3\n")
    with pytest.raises(ConfigurationError, match=r"\[kite\]"):
        load_config(bad)


@pytest.mark.parametrize("item, key", [("ilc.tol_x_m=-0.1", "ilc.tol_x_m"),
                                       ("control.dt_s=0", "control.dt_s"),
                                       ("path.kind=circle", "path.kind"),
                                       ("ilc.ds=0.003", "ilc.ds"),
                                       ("plant.vmax_mps='fast'", "plant.vmax_mps")])
def test_out_of_range_values_name_the_key(item, key):
    with pytest.raises(ConfigurationError, match=key.replace(".", r"\.")):
        load_config(overrides=[item])


def test_set_overrides_file_and_flags_override_all(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[run]\nlaps = 7\nmode = 'continuous'\n[ilc]\ndu_lim_deg = 0.5\n")
    config = load_config(cfg, ["ilc.du_lim_deg=2", "run.mode=discrete"], laps=3)
    assert config.params.du_lim_deg == 2.0 and config.mode == "discrete" and config.laps == 3
    # the resolved configuration round-trips through config.toml
    out = tmp_path / "resolved.toml"
    out.write_text(config.to_toml())
    assert load_config(out) == config


def test_bad_config_stops_before_running(tmp_path, capsys):
    code = main(["run", "--out", str(tmp_path / "x"), "--set", "ilc.tol_y_m=-1"])
    assert code == 2
    assert "ilc.tol_y_m" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_run_writes_the_interface(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "--laps", "3", "--out", str(out), "--quiet"]) == 0
    with open(out / "laps.csv") as handle:
        reader = csv.reader(handle)
        header = next(reader)
        rows = list(reader)
    assert tuple(header) == LAPS_COLUMNS and len(rows) == 3
    assert header[:9] == ["lap", "lap_time_s", "mean_speed_mps", "performance_index", "ear",
                          "max_waypoint_miss_m", "final_heading_error_deg", "lp_status",
                          "update_ms"]
    ears = [float(r[4]) for r in rows]
    assert ears[0] < ears[1] < ears[2]
    assert (out / "trajectories.csv").read_text().splitlines()[0].split(",") == \
        list(TRAJECTORY_COLUMNS)
    assert (out / "iterations.csv").read_text().splitlines()[0].split(",") == \
        list(ITERATION_COLUMNS)
    summary = json.loads((out / "summary.json").read_text())
    for key in ("ear_gain_percent", "lap_time_ratio_last_first", "converged",
                "worst_waypoint_miss_m"):
        assert key in summary
    assert summary["ear_gain_percent"] > 0 and summary["lap_time_ratio_last_first"] < 1
    for name in ("polar.png", "performance.png", "ear.png", "paths.png", "par.png"):
        assert (out / name).stat().st_size > 1000
    # t_s restarts at 0 each lap
    with open(out / "trajectories.csv") as handle:
        traj = list(csv.DictReader(handle))
    starts = [float(r["t_s"]) for i, r in enumerate(traj)
              if i == 0 or r["lap"] != traj[i - 1]["lap"]]
    assert starts == [0.0, 0.0, 0.0]
    # plot redraws from the files alone
    (out / "ear.png").unlink()
    assert main(["plot", str(out)]) == 0 and (out / "ear.png").exists()


def test_bench_writes_its_csv_interface(tmp_path, capsys):
    # `flexilc bench --quick`: the table and bench.csv with the columns and names issue 3
    # specifies (timings themselves are not asserted: no timed tests)
    assert main(["bench", "--quick", "--out", str(tmp_path)]) == 0
    with open(tmp_path / "bench.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["name", "n_steps", "median_ms", "min_ms", "max_ms", "repeats"]
    by_name = {}
    for name, n_steps, median, low, high, repeats in rows[1:]:
        by_name.setdefault(name, []).append(int(n_steps))
        assert 0.0 < float(low) <= float(median) <= float(high)
        assert int(repeats) >= 1
    parts = ["reparameterize", "linearize", "discretize", "lp_build", "lp_solve",
             "next_reference"]
    for name in ["update", "update_full_g"] + [f"update.{p}" for p in parts]:
        assert by_name[name] == [200, 400], name
    for name in ["simulate_lap", "simulate_lap_python", "default_run", "update_in_run"]:
        assert len(by_name[name]) == 1, name
    assert "real time" in capsys.readouterr().out


def test_installed_version_is_the_package_version():
    # pyproject.toml reads the version from flexilc.__version__ (the one place it is written);
    # a mismatch here means the environment was installed from another version: reinstall
    assert importlib.metadata.version("flexilc") == flexilc.__version__


def test_numeric_csv_is_savetxt_byte_for_byte(tmp_path):
    # trajectories.csv and iterations.csv are an interface: the bulk writer must give the
    # bytes np.savetxt with "%d,%.10g,..." gave, for awkward values too
    import numpy as np

    from flexilc.results import _format_rows

    rng = np.random.default_rng(7)
    data = rng.normal(size=(45_001, 4)) * np.logspace(-12, 12, 4)
    data[:, 0] = rng.integers(1, 30, size=len(data))
    data[3, 1:] = [np.nan, -0.0, 1e300]
    data[4, 1:] = [-np.inf, 5e-324, 123456789.0123]
    columns = ("lap", "a", "b", "c")
    (tmp_path / "a.csv").write_text("lap,a,b,c\n" + _format_rows(columns, data[:10])
                                    + _format_rows(columns, data[10:]))
    with open(tmp_path / "b.csv", "w") as handle:
        handle.write("lap,a,b,c\n")
        np.savetxt(handle, data, fmt="%d,%.10g,%.10g,%.10g")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert _format_rows(("lap", "a"), np.zeros((0, 2))) == ""


def test_the_command_runs_as_a_program(tmp_path):
    # `python -m flexilc` (like the flexilc command) calls main() without arguments: the
    # path that freezes the garbage collector for a faster exit, which tests calling
    # main([...]) in-process do not take
    import subprocess
    import sys

    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "flexilc", "run", "--laps", "2", "--out",
                           str(out), "--quiet"], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "done in" in done.stdout
    for name in ("laps.csv", "trajectories.csv", "paths.png", "par.png"):
        assert (out / name).stat().st_size > 100
