"""Campaigns: many closed-loop flights of missions across disturbances and seeds, on Ray.

Modules: ``spec`` (the TOML spec, validated with key paths), ``sampling`` (grid and seeded
random draws -> trials), ``trial`` (one trial in ``sim`` or ``mock`` mode -> one metrics row),
``store`` (the SQLite results table), ``runner`` (Ray tasks, retries, timeouts, resume),
``report`` (report.md + PNGs), ``cli`` (``gcs campaign``). Schema: campaigns/README.md.
"""
