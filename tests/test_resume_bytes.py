"""A resumed run is byte for byte the run that never stopped, wherever it stopped.

The checkpoint holds what the next update's LP starts from (HiGHS's last optimal basis) as
well as the next reference, start and step rule; each solve loads its model afresh, so a
solve depends on its model and that basis alone (EconomicLP). Before, the resumed LP started
without the basis, and HiGHS's model changed in place between laps solved differently from a
fresh one: 24-247 laps.csv values differed by up to 1.8e-11 relative.
"""

from __future__ import annotations

from pathlib import Path

import highspy
import numpy as np
import pytest

from flexilc.cases.awe import build_awe_case
from flexilc.config import load_config
from flexilc.core import ConfigurationError
from flexilc.results import CHECKPOINT
from flexilc.runner import run_to_folder

ROOT = Path(__file__).resolve().parents[1]
LAPS = 6

CASES = {
    # the paper's defaults: resumed after lap 2 or 4, 3-32 values differed
    "default": (None, []),
    # node rows (the sparse formulation): resumed after any lap, 10-54 values differed
    "corridor_turn_rate": (None, ["constraints.corridor_m=5",
                                  "constraints.turn_rate_max_rad_s=2"]),
    # the proximal QP, soft boxes, the lap filter, with inner iterations (no difference was
    # measured before either: here to keep it so)
    "robustness_all_inner": (ROOT / "examples" / "robustness_all.toml",
                             ["ilc.inner_iterations=2"]),
}


def _laps_without_update_ms(folder: Path) -> list[list[str]]:
    header, *lines = (folder / "laps.csv").read_text().splitlines()
    skip = header.split(",").index("update_ms")  # a wall time
    return [[v for i, v in enumerate(line.split(",")) if i != skip] for line in lines]


def _run(folder: Path, config_file, sets, laps: int, mode: str) -> None:
    outcome = run_to_folder(load_config(config_file, sets, laps, mode), folder)
    assert outcome.result.error is None and outcome.laps_written == laps


def _assert_identical(folder: Path, whole: Path) -> None:
    assert _laps_without_update_ms(folder) == _laps_without_update_ms(whole)
    for name in ("trajectories.csv", "iterations.csv"):
        assert (folder / name).read_bytes() == (whole / name).read_bytes(), name


@pytest.mark.parametrize("mode", ["discrete", "continuous"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_resume_after_any_lap_is_byte_identical(tmp_path, case, mode):
    config_file, sets = CASES[case]
    whole = tmp_path / "whole"
    _run(whole, config_file, sets, LAPS, mode)
    for stop in range(1, LAPS):
        part = tmp_path / f"stopped-after-{stop}"
        _run(part, config_file, sets, stop, mode)
        with np.load(part / CHECKPOINT) as checkpoint:
            assert checkpoint["lp_basis_columns"].size > 0  # the basis is kept
        outcome = run_to_folder(None, part, how="resume", laps=LAPS)
        assert outcome.laps_before == stop and outcome.result.error is None
        _assert_identical(part, whole)


def test_a_checkpoint_without_the_basis_resumes_from_a_cold_start(tmp_path):
    # a checkpoint written before the basis was kept: the first resumed LP starts HiGHS
    # without it (the same optimum to rounding: 1e-9 relative is the CSVs' 10 digits)
    whole, part = tmp_path / "whole", tmp_path / "part"
    _run(whole, None, [], 4, "discrete")
    _run(part, None, [], 2, "discrete")
    with np.load(part / CHECKPOINT) as checkpoint:
        old = {k: checkpoint[k] for k in checkpoint.files if not k.startswith("lp_")}
    np.savez(part / CHECKPOINT, **old)
    outcome = run_to_folder(None, part, how="resume", laps=4)
    assert outcome.result.error is None and outcome.laps_written == 4
    for got, want in zip(_laps_without_update_ms(part), _laps_without_update_ms(whole),
                         strict=True):
        for a, b in zip(got, want, strict=True):
            try:
                assert float(a) == pytest.approx(float(b), rel=1e-9, abs=1e-12, nan_ok=True)
            except ValueError:
                assert a == b


def _lp_and_model():
    """The AWE case's LP and one lap's model (the first update's), to solve again."""
    case = build_awe_case()
    lap = case.simulator.simulate_lap(case.initial_state, case.initial_reference)
    calls = []
    lp = case.ilc.lp
    solve = lp.solve

    def spy(*args, **kwargs):
        calls.append((args, kwargs))
        return solve(*args, **kwargs)

    lp.solve = spy
    case.ilc.update(lap, case.initial_reference, case.initial_state)
    del lp.solve
    return case, calls[0]


def test_a_restored_warm_start_solves_as_the_lp_it_was_taken_from():
    # an LP solved twice, its basis carried to a new EconomicLP: both then solve a changed
    # LP (the waypoint rows shifted 1 mm, costs scaled: a few pivots from the basis) to the
    # same bits, and the restored one takes the same pivots
    case, (args, kwargs) = _lp_and_model()
    Ad, Bd, x_nominal, u_nominal = args[:4]
    shifted = x_nominal + 1e-3
    first = case.ilc.lp
    first.solve(*args, **kwargs)
    state = first.warm_start()
    assert set(state) == {"lp_structure", "lp_basis_columns", "lp_basis_rows"}
    restored = build_awe_case().ilc.lp
    restored.restore_warm_start(state)
    cold = build_awe_case().ilc.lp
    results = [lp.solve(Ad, 1.5 * Bd, shifted, u_nominal, *args[4:], **kwargs)
               for lp in (first, restored, cold)]
    assert all(r.status == "Optimal" for r in results)
    np.testing.assert_array_equal(results[1].du, results[0].du)
    assert results[1].objective == results[0].objective
    # without the basis: the same optimum, to the LP's tolerances (1e-9 of |du| ~ 1e-2)
    np.testing.assert_allclose(results[2].du, results[0].du, rtol=0, atol=1e-9)


def test_a_warm_start_of_another_model_is_ignored():
    # a basis whose sizes or formulation do not match the model is dropped (a cold start)
    case, (args, kwargs) = _lp_and_model()
    lp = case.ilc.lp
    reference = lp.solve(*args, **kwargs)
    state = lp.warm_start()
    for wrong in ({**state, "lp_basis_columns": state["lp_basis_columns"][:-1]},
                  {**state, "lp_structure": np.array("sparse")}):
        other = build_awe_case().ilc.lp
        other.restore_warm_start(wrong)
        result = other.solve(*args, **kwargs)
        assert result.status == "Optimal"
        np.testing.assert_allclose(result.du, reference.du, rtol=0, atol=1e-9)
    assert build_awe_case().ilc.lp.warm_start() == {}  # nothing solved yet: nothing kept


@pytest.mark.parametrize("key, value, match", [
    ("lp_basis_columns", np.array([0, 1, 7], dtype=np.int8), "lp_basis_columns"),
    ("lp_basis_rows", np.zeros((2, 2), dtype=np.int8), "lp_basis_rows"),
    ("lp_structure", np.array("simplex/3"), "lp_structure"),
])
def test_a_malformed_warm_start_is_named(key, value, match):
    state = {"lp_structure": np.array("condensed/0"),
             "lp_basis_columns": np.zeros(4, dtype=np.int8),
             "lp_basis_rows": np.ones(2, dtype=np.int8), key: value}
    with pytest.raises(ConfigurationError, match=match):
        build_awe_case().ilc.lp.restore_warm_start(state)
    del state[key]
    with pytest.raises(ConfigurationError, match=f"{key} missing"):
        build_awe_case().ilc.lp.restore_warm_start(state)


def test_highs_status_codes_are_the_ones_the_checkpoint_stores():
    # the checkpoint stores HighsBasisStatus as its integer value: 0..4
    assert [int(s) for s in highspy.HighsBasisStatus.__members__.values()] == [0, 1, 2, 3, 4]


def test_a_model_highs_refuses_is_loaded_once_more_afresh_then_named(monkeypatch):
    # a half-loaded model is never solved: a refused addRows gets a new HiGHS instance, and
    # if that refuses too the update fails naming the model's size
    import flexilc.core.economic_lp as economic_lp
    from flexilc.core import FlexILCError

    case, (args, kwargs) = _lp_and_model()
    lp = case.ilc.lp
    reference = lp.solve(*args, **kwargs)
    add_rows, refusals = economic_lp._QuietHighs.addRows, []

    def refuse(self, *a):
        if len(refusals) < limit:
            refusals.append(self)
            return highspy.HighsStatus.kError
        return add_rows(self, *a)

    monkeypatch.setattr(economic_lp._QuietHighs, "addRows", refuse)
    limit = 1
    again = lp.solve(*args, **kwargs)
    assert len(refusals) == 1 and refusals[0] is not lp._highs  # a new instance solved it
    np.testing.assert_allclose(again.du, reference.du, rtol=0, atol=1e-9)
    limit = 3
    with pytest.raises(FlexILCError, match=r"HiGHS refused the model \(200 columns"):
        lp.solve(*args, **kwargs)
