"""The vehicle's onboard flight logs over the MAVLink log protocol: list, download with resume
(:mod:`gcs.logs.client`), and ``gcs logs`` / ``gcs run --pull-log`` (:mod:`gcs.logs.cmd`)."""
