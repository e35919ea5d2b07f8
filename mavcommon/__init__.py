"""MAVLink facts shared by the ground station (``gcs``) and the bundled mock (``sitl_mock``).

Imports nothing of the repo: signing-key derivation, the autopilots' mode tables and the tlog
record format live here once, so the two sides cannot disagree on them.
"""
