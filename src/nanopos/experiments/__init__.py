"""Layer 3, the experiments: scenario files and their schema (``scenario``), results
on disk (``results``), the report beside the paper (``report``), the figures
(``plots``) and the ``nanopos`` command (``cli``); the typed case record of
metrics.json (``records``) and the folder swap every command publishes with
(``publish``); the scenario loader's parts (``scenario_schema``, ``scenario_cases``,
``scenario_check``, ``scenario_montecarlo``, with ``scenario`` as their front); at
scale: one case as the unit of work (``case_run``), the local pool and Dask executors
(``executors``, ``dask_worker``), a run with its resume journal (``campaign``) and
the Monte-Carlo statistics, report and plots (``montecarlo``).

May import every layer below (physics, control, cosim) and the studies; nothing
imports it.  Never shipped inside an FMU.
"""
