"""Batch embedding, scanning and verification of mesh catalogues on Dask (issue 14).

The engine behind ``meshmark batch embed|scan|verify`` (:mod:`meshlab_filters.cli.batch`),
split by role:

* :mod:`~meshlab_filters.batch.sources` — items of files, folders and manifests, their
  names (``OUT/<name>``, ``OUT/<stem>.key.json``), their bytes;
* :mod:`~meshlab_filters.batch.workers` — the worker functions ``embed_item``,
  ``describe_item``, ``scan_item``, ``verify_item``: the only code that runs on workers.
  Work items carry bytes, so workers need no shared disk; only the client writes files,
  the journal, the report and the registry (SQLite is single-writer);
* :mod:`~meshlab_filters.batch.run` — the Dask client (a ``LocalCluster`` or
  ``--scheduler``), the submission loop, the progress bar;
* :mod:`~meshlab_filters.batch.embed` — ``batch embed``'s client: plan, resume, write each
  item's mesh and key through one ``meshmark.files.FileSet``, journal line last;
* :mod:`~meshlab_filters.batch.journal` — the append-only journal, the folder lock;
* :mod:`~meshlab_filters.batch.scan` — ``batch scan``/``batch verify``'s client;
* :mod:`~meshlab_filters.batch.report` — ``report.csv`` and ``report.jsonl``.

One bad file is one failed row: every worker function catches its errors, and a task
whose worker died (``KilledWorker``) becomes a failed row too. Importing this package
does not import Dask (the command line lists ``batch`` without it).
"""

from __future__ import annotations

from meshlab_filters.batch.embed import EmbedBatch, EmbedOptions
from meshlab_filters.batch.report import REPORT_COLUMNS, Report, report_prefix
from meshlab_filters.batch.run import dask_client
from meshlab_filters.batch.scan import ReadBatch
from meshlab_filters.batch.sources import Source, discover, key_name, read_verify_manifest
from meshlab_filters.batch.workers import one_line

__all__ = ["REPORT_COLUMNS", "EmbedBatch", "EmbedOptions", "ReadBatch", "Report", "Source",
           "dask_client", "discover", "key_name", "one_line", "read_verify_manifest",
           "report_prefix"]
