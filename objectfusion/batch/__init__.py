"""``objectfusion batch``: many recordings, one run folder each, in parallel, one report.

- :mod:`~objectfusion.batch.specs`: SPEC arguments (folders, bags, ``synthetic:NAME``, text files
  listing them) to recordings with stable folder names;
- :mod:`~objectfusion.batch.recording`: one recording's run in a worker (failure recorded, not raised);
- :mod:`~objectfusion.batch.local_pool` / :mod:`~objectfusion.batch.ray_pool`: the engines
  (local worker processes, or Ray tasks on a local instance or a cluster);
- :mod:`~objectfusion.batch.driver`: skip finished recordings, run the rest, write the report;
- :mod:`~objectfusion.batch.report` and :mod:`~objectfusion.batch.thumbnail`: ``report.csv``,
  ``report.html`` and the top-down map images.

This package's modules import torch only inside the worker functions, so worker processes can
limit their thread counts before torch loads.
"""
