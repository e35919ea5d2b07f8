"""The read-only web view (docs/web.md): ``gcs serve`` (the run browser) and ``--web`` on
``gcs run --headless`` (a live view of the flight, and of a fleet).

Modules: :mod:`~gcs.web.scene` (what does not move: reference, obstacles, fences),
:mod:`~gcs.web.feed` (a thread of its own pulling snapshots into bounded JSON frames),
:mod:`~gcs.web.runs` (run directories, their files, tlog replays; traversal refused),
:mod:`~gcs.web.app` (the Starlette app: GET and one send-only WebSocket, token, limits),
:mod:`~gcs.web.server` (uvicorn on its own thread and event loop; where it may bind),
:mod:`~gcs.web.live` (wrapping a flight in the view), :mod:`~gcs.web.cmd` (``gcs serve``).
The page (``static/``) is plain JavaScript on <canvas>: no library, nothing fetched from
elsewhere.
"""
