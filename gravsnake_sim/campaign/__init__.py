"""Validation campaigns (``gravsnake campaign``, docs/campaigns.md): a spec of plants, moves, laws,
faults, seeds and targets (``spec.py``), one lock-step closed-loop run a task (``task.py``,
``faults.py``), run on dask.distributed into Parquet parts (``runner.py``), the report and its
verdict against the targets (``report.py``). No ROS: the tasks run the controller's core.
"""
