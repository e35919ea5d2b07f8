"""The offline study of the seed paper, apart from the ground station: the paper's scenario
(``study.scenario``, defined once), the reproduction (``study.reproduce``, with
``study.figures``, ``study.results_md`` and its ``study.discussion``; ``study.md_format``
their shared formatting) and the solver benchmark (``study.bench``).
Imports ``controller`` only; ``gcs.cli`` registers ``gcs reproduce`` and ``gcs bench``."""
