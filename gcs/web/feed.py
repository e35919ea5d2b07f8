"""The live feed: a thread of its own reads every flying session's snapshot at up to 10 Hz and
turns it into small JSON frames for the web page; the web server only ever reads what this
feed has already made.

Never blocking the control loop: the feed *pulls* — :meth:`FlightSession.snapshot` (the same
cheap, lock-briefly call the TUI's child makes at 10 Hz) and the session's own events.jsonl,
read from the file's last offset (the record flushes each line) — so nothing is pushed into,
queued on or called back from the control thread. The frames it keeps are a bounded deque
(drop-oldest, :data:`KEEP_FRAMES`); a reader that falls further behind than that (a slow or
stuck browser) gets the whole state again (:meth:`LiveFeed.initial`) instead of a backlog.
An exception while polling is counted (:attr:`LiveFeed.errors`) and the next poll goes on.

Frames (JSON text): ``{"type": "frame", "seq": n, "vehicles": {name: state}, "samples":
{name: [[t, x, y, z, ref_z, err], ...]}, "events": {name: [event, ...]}, "separation":
{...}}`` where ``samples`` and ``events`` hold only what is new since the previous frame.
:meth:`LiveFeed.initial` is ``{"type": "init", ...}`` with the scenes (:mod:`gcs.web.scene`),
the full (thinned) histories, the latest states and the last events. Positions are the page
frame (ENU m): a vehicle's home for one vehicle, the fleet's shared frame for a fleet.
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller import frames
from gcs.web.scene import vehicle_scene

#: Frames kept for readers that are a little behind (10 s at 10 Hz).
KEEP_FRAMES = 100
#: History samples kept per vehicle (at 10 Hz: 20 min) and sent to a new page at most.
KEEP_SAMPLES = 12000
SEND_SAMPLES = 3000
#: Events kept per vehicle for a new page, and read from events.jsonl per poll at most.
KEEP_EVENTS = 50
READ_EVENTS_BYTES = 256 * 1024


@dataclass(frozen=True)
class Vehicle:
    """One vehicle the feed watches: its session (``snapshot()``, ``mission``, ``run_dir``)
    and its ``home`` in the page frame ((3,) ENU m; zeros for a single vehicle)."""

    session: Any
    home: np.ndarray


#: Returns the vehicles to watch now (name -> Vehicle); may be empty before a flight starts.
Sources = Callable[[], dict[str, Vehicle]]


def _num(v: Any, nd: int = 3) -> float | None:
    if v is None:
        return None
    f = float(v)
    return round(f, nd) if math.isfinite(f) else None


def _vec(v: Any, nd: int = 3) -> list[float | None] | None:
    return None if v is None else [_num(x, nd) for x in v]


def vehicle_state(snap: Any, mission: Any, home: np.ndarray) -> dict[str, Any]:
    """One vehicle's figures at one instant (page frame ENU m, m/s, rad, vehicle s) from a
    :class:`gcs.engine.SessionSnapshot`: link, mode, armed, phase, position, heading, world
    velocity, battery, solve times, fallbacks, |u_i|/u_max_i, the reference now and the
    tracking error (while tracking or paused), the predicted NMPC horizon."""
    pos = None if snap.position_enu is None else np.asarray(snap.position_enu, float) + home
    vel = None
    if snap.velocity_body is not None and snap.yaw_rad is not None:
        vel = frames.body_to_world_enu(np.asarray(snap.velocity_body, float), snap.yaw_rad)
    ref = err = None
    if str(snap.phase) in ("tracking", "paused"):
        ref = np.asarray(mission.reference.sample(snap.elapsed_s).eta[:3], float) + home
        if pos is not None:
            err = float(np.linalg.norm(pos - ref))
    u_max = np.asarray(mission.vehicle.model.u_max, float)
    u_ratio = None
    if snap.last_u_sent is not None:
        u_ratio = (np.abs(np.asarray(snap.last_u_sent, float)) / u_max).tolist()
    horizon = None
    step = snap.last_step
    if step is not None and str(snap.phase) in ("tracking", "paused", "prestream"):
        pred = np.asarray(step.predicted_states, float)[:, :3] + home
        horizon = [_vec(p) for p in pred if np.all(np.isfinite(p))]
    return {
        "t": _num(snap.vehicle_time_s),
        "link": snap.link_status,
        "heartbeat_age_s": _num(snap.heartbeat_age_s, 2),
        "autopilot": snap.autopilot,
        "mode": snap.mode,
        "armed": bool(snap.armed),
        "landed": snap.landed_state,
        "phase": str(snap.phase),
        "progress": _num(snap.progress),
        "elapsed_s": _num(snap.elapsed_s),
        "pos": _vec(pos),
        "yaw": _num(snap.yaw_rad, 4),
        "vel": _vec(vel),
        "battery_v": _num(snap.battery_voltage_v, 2),
        "battery_pct": snap.battery_remaining_pct,
        "solve_ms_median": _num(snap.solve_ms_median),
        "solve_ms_p99": _num(snap.solve_ms_p99),
        "fallbacks": int(snap.fallbacks),
        "u_ratio": _vec(u_ratio),
        "u_ratio_max": None if u_ratio is None else _num(max(u_ratio)),
        "steps": int(snap.steps),
        "missed_periods": int(snap.missed_periods),
        "ref": _vec(ref),
        "err": _num(err),
        "horizon": horizon,
        "result": snap.result,
        "reason": snap.reason,
        "tripped": snap.tripped,
    }


class EventTail:
    """The new lines of one events.jsonl since the last read (a partial last line waits for
    its newline); each event as {t, kind, severity, message}."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0
        self._rest = b""

    def read(self) -> list[dict[str, Any]]:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                data = fh.read(READ_EVENTS_BYTES)
        except OSError:
            return []
        self.offset += len(data)
        data = self._rest + data
        lines = data.split(b"\n")
        self._rest = lines.pop()
        out = []
        for line in lines:
            with contextlib.suppress(ValueError):
                ev = json.loads(line)
                out.append(
                    {
                        "t": _num(ev.get("t_vehicle_s")),
                        "kind": str(ev.get("kind", "")),
                        "severity": str(ev.get("severity", "info")),
                        "message": str(ev.get("message", ""))[:300],
                    }
                )
        return out


class _Track:
    """One vehicle's history: scene, samples, last events, last state, event tail."""

    def __init__(self, name: str, v: Vehicle) -> None:
        self.session = v.session
        self.home = np.asarray(v.home, dtype=float)
        self.scene = vehicle_scene(name, v.session.mission, self.home)
        self.samples: deque[list[Any]] = deque(maxlen=KEEP_SAMPLES)
        self.events: deque[dict[str, Any]] = deque(maxlen=KEEP_EVENTS)
        self.state: dict[str, Any] | None = None
        self.tail = EventTail(Path(v.session.run_dir) / "events.jsonl")
        self.last_t: float | None = None


def _thin(values: list, n: int) -> list:
    if len(values) <= n:
        return list(values)
    k = -(-len(values) // n)
    out = values[::k]
    if (len(values) - 1) % k:
        out.append(values[-1])
    return out


class LiveFeed:
    """See the module docstring. ``sources`` gives the vehicles to watch (called every poll;
    a vehicle that appears or leaves makes every page start again from :meth:`initial`);
    ``rate_hz`` <= 10; ``separation_m``: a fleet's minimum separation (each vehicle gets a
    circle of half of it, and pairwise distances are sent), None for one vehicle."""

    def __init__(
        self,
        sources: Sources,
        *,
        rate_hz: float = 10.0,
        title: str = "",
        separation_m: float | None = None,
    ) -> None:
        self.sources = sources
        self.period_s = 1.0 / min(max(float(rate_hz), 0.1), 10.0)
        self.title = title
        self.separation_m = separation_m
        self.seq = 0
        #: seq of the frame where the set of vehicles last changed
        self.roster_seq = 0
        self.errors = 0
        self.last_error = ""
        self._tracks: dict[str, _Track] = {}
        self._frames: deque[tuple[int, str]] = deque(maxlen=KEEP_FRAMES)
        self._last_sep: dict[str, Any] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ thread
    def start(self) -> None:
        """Poll on a daemon thread of its own until :meth:`stop`."""
        self._thread = threading.Thread(target=self._run, name="gcs-web-feed", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop polling after one last poll (so the page gets the final state)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.poll_safely()

    def _run(self) -> None:
        nxt = time.monotonic()
        while not self._stop.is_set():
            self.poll_safely()
            nxt = max(nxt + self.period_s, time.monotonic())
            self._stop.wait(max(0.0, nxt - time.monotonic()))

    def poll_safely(self) -> None:
        """:meth:`poll`, an exception counted instead of raised."""
        try:
            self.poll()
        except Exception as exc:  # the view must never take anything else down
            self.errors += 1
            self.last_error = repr(exc)

    # ------------------------------------------------------------------ polling
    def poll(self) -> None:
        """Read every vehicle once and publish one frame."""
        states: dict[str, Any] = {}
        samples: dict[str, list] = {}
        events: dict[str, list] = {}
        current = dict(self.sources())
        gone = [name for name in self._tracks if name not in current]
        if gone:  # a vehicle no longer watched (the station's mission changed): off the page
            with self._lock:
                for name in gone:
                    del self._tracks[name]
                self.roster_seq = self.seq + 1
        for name, v in current.items():
            tr = self._tracks.get(name)
            if tr is None or tr.session is not v.session:
                tr = _Track(name, v)
                with self._lock:
                    self._tracks[name] = tr
                    self.roster_seq = self.seq + 1  # pages need this vehicle's scene
            st = vehicle_state(tr.session.snapshot(), tr.session.mission, tr.home)
            states[name] = st
            new = []
            if (
                st["pos"] is not None
                and st["t"] is not None
                and (tr.last_t is None or st["t"] > tr.last_t)
            ):
                tr.last_t = st["t"]
                ref_z = None if st["ref"] is None else st["ref"][2]
                new.append([st["t"], *st["pos"], ref_z, st["err"]])
            evs = tr.tail.read()
            with self._lock:
                tr.state = st
                tr.samples.extend(new)
                tr.events.extend(evs)
            samples[name] = new
            events[name] = evs
        frame = {
            "type": "frame",
            "vehicles": states,
            "samples": samples,
            "events": events,
            "separation": self._separation(states),
        }
        with self._lock:
            self.seq += 1
            frame["seq"] = self.seq
            self._frames.append((self.seq, json.dumps(frame, allow_nan=False)))
            self._last_sep = frame["separation"]

    def _separation(self, states: dict[str, Any]) -> dict[str, Any] | None:
        if self.separation_m is None:
            return None
        names = sorted(states)
        pairs = {}
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                pa, pb = states[a]["pos"], states[b]["pos"]
                pairs[f"{a}-{b}"] = None if pa is None or pb is None else _num(math.dist(pa, pb))
        return {"min_separation_m": self.separation_m, "pairs": pairs}

    # ------------------------------------------------------------------ readers
    def initial(self) -> tuple[int, str]:
        """(seq, JSON text) of the whole state now, for a new or a fallen-behind page."""
        with self._lock:
            vehicles = {
                name: {
                    "scene": tr.scene,
                    "samples": _thin(list(tr.samples), SEND_SAMPLES),
                    "events": list(tr.events),
                    "state": tr.state,
                }
                for name, tr in self._tracks.items()
            }
            seq = self.seq
            last = self._last_sep
        doc = {
            "type": "init",
            "seq": seq,
            "title": self.title,
            "vehicles": vehicles,
            "separation": last,
            "separation_m": self.separation_m,
        }
        return seq, json.dumps(doc, allow_nan=False)

    def frames_since(self, seq: int) -> list[str] | None:
        """The frames after ``seq`` (oldest first; [] if none), or None when some were
        already dropped or a vehicle was added since (the reader must start again from
        :meth:`initial`)."""
        with self._lock:
            if self.seq == seq:
                return []
            if self.roster_seq > seq or not self._frames or self._frames[0][0] > seq + 1:
                return None
            return [text for s, text in self._frames if s > seq]
