"""Orchestration: every run of many episodes goes through here (below ``commands/``, above ``tasks/``
and ``plots/``).

* `training`: the ``--train`` pipeline from the shipped sample data (ingest -> fit -> classifier ->
  motor network), reused by seed;
* `task_run`: ``ks run-task``'s one episode or N trials as a ``task_run`` artifact;
* `spec`, `conditions`, `units`, `cells`, `least_grip`, `runner`, `outputs`, `tables`, `regression`: ``ks study``,
  a study file's tasks x arms x conditions x seeds on one `ks_cli.parallel.UnitPool`, its winner
  rules, tables, ``study.h5``, figure and regression file (docs/studies.md).
"""

from ks_cli.studies.outputs import check_docs_target, finish_study
from ks_cli.studies.runner import StudyResult, run_study
from ks_cli.studies.spec import StudySpec, list_studies, load_study
from ks_cli.studies.tables import TABLES as STUDY_TABLES

__all__ = ["STUDY_TABLES", "StudyResult", "StudySpec", "check_docs_target", "finish_study", "list_studies",
           "load_study", "run_study"]
