"""The vehicle's parameters: QGroundControl ``.params`` files, the MAVLink parameter protocol
with each autopilot's value encoding, diff and verified push (``gcs params``), and the
preflight's checks of the offboard parameters against a mission (:mod:`gcs.params.offboard`).
"""
