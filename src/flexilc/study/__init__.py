"""Studies: parameter sweeps and Monte-Carlo runs of the AWE case on Dask distributed.

``flexilc sweep STUDY.toml`` loads a study file (:func:`load_study`: every case built and
validated before any runs), runs every case not finished yet as a run folder of ``flexilc
run`` on a Dask cluster (:func:`run_study`), and writes the results table and the response
figure. See docs/sweeps.md. Dask and pyarrow are imported only when a study runs (the
``dask`` extra).
"""

from .execute import StudyOutcome, finished_row, require_dask, run_case, run_study
from .figure import plot_response, response_series
from .spec import Study, StudyCase, case_id_of, load_study, study_from_dict
from .table import RESULT_COLUMNS, result_columns, write_results

__all__ = ["Study", "StudyCase", "StudyOutcome", "load_study", "study_from_dict", "case_id_of",
           "run_study", "run_case", "finished_row", "require_dask", "plot_response",
           "response_series", "RESULT_COLUMNS", "result_columns", "write_results"]
