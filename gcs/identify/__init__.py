"""System identification of the vehicle's velocity loop from flight logs (`gcs identify`).

``data`` reads tlogs into commands + body velocities, ``fit`` fits the paper's first-order
model per axis (optionally with a delay), ``write`` updates a mission's [vehicle] table,
``excitation`` builds bounded excitation inputs, ``flight`` flies them (``gcs identify --fly``,
through :mod:`gcs.engine.excitation`), ``cmd`` is the CLI.
"""
