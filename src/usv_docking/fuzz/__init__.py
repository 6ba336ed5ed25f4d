"""Seeded, bounded fuzz targets: bad input never crashes a node, poisons a filter or passes a check (issue 21).

Each target feeds one input boundary of the stack random, garbage and damaged
input and counts every outcome; a *bar* is a rule over those counts (``0
exceptions escaping``, ``0 damaged images passing the check``, ...). Targets
(one function each, :data:`TARGETS`):

==============  =====================================================================================
``decoder``     the UART framing (:mod:`usv_docking.stm32.fuzz`): lost / inserted bytes, bit flips,
                repeated frames in a continuous stream, then random bytes
                (:mod:`usv_docking.fuzz.link`)
``mcu_sim``     random, garbage, damaged, repeated and foreign command streams into the simulated
                MCU's firmware loop (:class:`~usv_docking.stm32.mcu_sim.McuSim`), against a reference
                state machine fed only the intact frames (:mod:`usv_docking.fuzz.link`)
``dataset``     random corruptions of a small generated scene (images, labels.csv, meta.yaml)
                through the reader, ``dataset_check`` and ``dataset_check --repair``
                (:mod:`usv_docking.fuzz.dataset`)
``checkpoint``  byte flips, truncations, random files and crafted metadata of a tiny direct-regression
                checkpoint and a keypoint checkpoint through ``load_estimator``
                (:mod:`usv_docking.fuzz.checkpoint`)
``filter``      random estimates (huge, NaN, inf, asymmetric or non-PSD covariances, huge poses),
                boat poses and clock jumps through DockFilter, DockingSupervisor and sync_filter
                (:mod:`usv_docking.fuzz.pbvs`)
==============  =====================================================================================

Sizes: ``full`` (each target at most about two minutes on the 2-core development
machine) and ``smoke`` (a few seconds each, for ``test/unit/test_fuzz_smoke.py``).
The counts depend only on the target, the size and the seed.

Command line (``make fuzz``)::

    python -m usv_docking.fuzz [--smoke] [--targets decoder filter ...] [--seed N] [--output FILE.json [--merge]]

prints one line per target and writes, per target, the cases tried, every outcome
counted, a few examples of what went wrong, the wall and CPU seconds (the
machine may be shared) and each bar with its value and verdict; exit status 1
when a bar fails. ``--merge`` keeps the other targets' results already in the
file (after a fix, rerun only the targets it touches).

Offline tooling only: nothing that runs on the boat imports this package, and
the heavy imports (torch) happen inside the target that needs them.
"""

from __future__ import annotations

from usv_docking.fuzz.core import SIZES, TARGETS, Bar, Report, failures, main, run_target

__all__ = ["SIZES", "TARGETS", "Bar", "Report", "failures", "main", "run_target"]
