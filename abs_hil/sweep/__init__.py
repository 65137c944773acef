"""``abs-hil sweep``: Monte Carlo sweeps of a scenario family on Dask distributed.

    abs-hil sweep evaluation|tuning|SPEC.toml [--count N] [--controllers LIST] [--gains PRESET]
                  [--slip-target LIST] [--sensors LIST] [--oracle] [--scheduler ADDRESS] [--workers N]
                  [--out DIR] [--resume] [--json FILE] [--plot FILE] [--time-limit S]

Draws N scenarios of the family (plant_sim.family), writes each as a complete scenario
file in DIR/scenarios (``abs-hil sim FILE`` re-runs any one alone), and runs every
(scenario, controller, gain preset, slip-target mode, sensors preset, information) cell
offline on Dask: an embedded LocalCluster (one worker process per core, one thread each)
or the scheduler at ``--scheduler tcp://HOST:8786``. A controller is NAME or NAME:PRESET
(``ndo:family-no-rbf``; ``--gains`` is the preset of a bare NAME, default ``tuned``). Every
cell has ``information = "ecu"`` (what the ECU receives: no surface code, no friction
curve); ``--oracle`` adds smc, pi and lqr with the true surface's curve by the hint
(``information = "oracle"``, hint mode only) as cells of their own. Each cell has a time
limit; a cell that fails, overruns or loses its worker is a row with its error. Rows go
to DIR/rows.jsonl as they come and to DIR/rows.parquet at the end; ``--resume`` keeps the
ok rows and refuses rows from another family spec. DIR/summary.json (and ``--json``)
holds ``runs``, ``failed``, ``workers``, ``wall_time_s``, ``stops_per_second`` and
``summary``: per cell the mean, median, p5, p95 and worst of slip_mae, stop_ratio (stop
distance / friction-peak ideal) and longest_lock_s, and the paired differences of
stop_ratio and slip_mae to the reference NDO (the first ``ndo`` controller asked for,
information ``ecu``) with a 95 % bootstrap interval. ``python -m abs_hil.sweep.breakdown
DIR`` splits the paired differences by scenario condition. docs/sweeps.md gives the
choices and their reasons.
"""

from __future__ import annotations

from .cli import add_parser

__all__ = ["add_parser"]
