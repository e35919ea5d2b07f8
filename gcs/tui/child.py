"""``python -m gcs.tui.child FD ARGS``: the flight session process behind
:class:`gcs.tui.session.SessionAdapter` (FD: its end of a socket pair; ARGS: JSON)."""

from __future__ import annotations

import json
import sys
from multiprocessing.connection import Connection

from gcs.tui.session import serve_child

if __name__ == "__main__":
    serve_child(Connection(int(sys.argv[1])), json.loads(sys.argv[2]))
