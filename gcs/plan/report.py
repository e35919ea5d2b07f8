"""``plan_report(mission)``: the whole-flight plan and the reference's feasibility, as findings.

This is what ``gcs check`` prints after the Theorem 1 numbers and what the engine's preflight
calls before arming: ``report.errors`` non-empty means refuse (exit 2); ``report.warnings`` are
printed, and are errors too under ``--strict``. Every finding is one line
``SEVERITY: phase: what, naming the obstacle, the distance, the place and the time``.
"""

from __future__ import annotations

from dataclasses import dataclass

from gcs.mission import Mission
from gcs.plan.feasibility import REFUSE_FACTOR, Feasibility, reference_feasibility
from gcs.plan.flight import plan_flight
from gcs.plan.segments import Finding, FindingSeverity, PhaseResult, Segment, _fmt_p, airspace_of


@dataclass(frozen=True)
class PlanReport:
    """Per-phase clearance results (``phases``, in flight order), the reference's
    ``feasibility``, and the ``findings`` (warnings and errors) of both."""

    mission_name: str
    margin_m: float
    phases: tuple[PhaseResult, ...]
    feasibility: Feasibility
    findings: tuple[Finding, ...]

    @property
    def errors(self) -> list[str]:
        """One line per refusal."""
        return [f.line() for f in self.findings if f.severity == FindingSeverity.ERROR]

    @property
    def warnings(self) -> list[str]:
        """One line per warning."""
        return [f.line() for f in self.findings if f.severity == FindingSeverity.WARNING]

    def refused(self, strict: bool = False) -> bool:
        """True if the flight must not start (any error; any warning too if ``strict``)."""
        return bool(self.errors or (strict and self.warnings))

    def reason(self, strict: bool = False) -> str:
        """The first refusal as one line, ``phase: what`` ('' if none)."""
        err, warn = FindingSeverity.ERROR, FindingSeverity.WARNING
        sev = (err, warn) if strict else (err,)
        first = next((f for f in self.findings if f.severity in sev), None)
        return "" if first is None else f"{first.phase}: {first.text}"

    def phase(self, name: str) -> PhaseResult | None:
        """The result of phase ``name`` (takeoff|transit|tracking|hold|landing|abort)."""
        return next((p for p in self.phases if p.phase == name), None)

    def segment(self, name: str) -> Segment | None:
        """The segment to fly for phase ``name``: the nominal one, or the clear alternative
        when it was rerouted; None if blocked without an alternative or absent."""
        ph = self.phase(name)
        return None if ph is None else ph.planned

    def lines(self) -> list[str]:
        """The human-readable report: one line per phase, per feasibility quantity, then the
        warnings and errors."""
        out = [
            f"plan: whole flight, clearance margin {self.margin_m:.2f} m to every obstacle's "
            "physical surface"
        ]
        for ph in self.phases:
            out.extend(_phase_lines(ph, self.margin_m))
        fz = self.feasibility
        out.append(
            f"feasibility: reference over {fz.t0:.2f}..{fz.t1:.2f} s (every "
            f"{fz.dt * 1000:.0f} ms) against the vehicle; refused above {REFUSE_FACTOR:g}x a limit"
        )
        for d in fz.demands:
            tag = {"ok": "ok", "warning": "OVER", "refused": "REFUSED"}[d.verdict]
            out.append(f"  {d.describe()}: {tag}")
        out.extend(self.warnings)
        out.extend(self.errors)
        return out


def _hit_text(ph: PhaseResult, planned: bool) -> str:
    h = ph.planned_worst if planned else ph.worst
    if h is None:
        return "no obstacles"
    return (
        f"min clearance {h.clearance_m:.2f} m to '{h.obstacle}' at {_fmt_p(h.point)}, "
        f"t = {h.t:.2f} s"
    )


def _phase_lines(ph: PhaseResult, margin: float) -> list[str]:
    name = f"  {ph.phase:<9}"
    seg = ph.nominal
    if ph.phase == "abort":
        return [f"{name}{seg.how}: {ph.note}"]
    if ph.note == "none":
        return [f"{name}{seg.how}"]
    dur = f" ({seg.duration_s:.1f} s)" if seg.duration_s > 0 else ""
    worst = ph.worst
    verdict = "clear"
    if ph.blocked:
        verdict = "BLOCKED, rerouted" if ph.rerouted else "BLOCKED"
    elif ph.rerouted:
        verdict = "clear, but replaced (the take-off column is cut short)"
    elif worst is not None and worst.clearance_m < margin:
        verdict = "the reference is inside the margin (the obstacle cost flies around it)"
    out = [f"{name}{seg.how}{dur}: {_hit_text(ph, False)}; {verdict}"]
    if ph.predicted is not None:
        best = min(ph.predicted_hits, key=lambda h: h.clearance_m)
        out.append(
            f"  {'':<9}-> {ph.predicted.how} ({ph.predicted.duration_s:.1f} s): min clearance "
            f"{best.clearance_m:.2f} m to '{best.obstacle}' at {_fmt_p(best.point)}, "
            f"t = {best.t:.2f} s"
        )
    if ph.rerouted and ph.planned is not None:
        p = ph.planned
        out.append(
            f"  {'':<9}-> rerouted: {p.how} ({p.duration_s:.1f} s): {_hit_text(ph, True)}"
        )
    faces = [f for f in ph.fence if f.face != "ground"]
    if faces:
        f = faces[0]
        out.append(
            f"  {'':<9}   geofence/ceiling: nearest {f.face} {f.distance_m:.2f} m at "
            f"{_fmt_p(f.point)}, t = {f.t:.2f} s"
        )
    return out


def plan_report(mission: Mission) -> PlanReport:
    """Plan and check the whole flight of ``mission`` and the reference's feasibility (pure:
    no vehicle, no I/O). ``report.errors`` non-empty: refuse to fly."""
    phases = plan_flight(mission)
    feas = reference_feasibility(
        mission.reference, mission.vehicle.model, 0.0, float(mission.plan.track_duration_s)
    )
    findings = [f for ph in phases for f in ph.findings]
    for d in feas.demands:
        if d.verdict == "refused":
            findings.append(Finding(
                "error", "feasibility",
                f"the reference demands {d.describe()}: "
                + ("not finite" if d.ratio == float("inf") else f"more than {REFUSE_FACTOR:g}x")
                + " the vehicle's limit; it cannot be followed",
            ))
        elif d.verdict == "warning":
            findings.append(Finding(
                "warning", "feasibility",
                f"the reference demands {d.describe()}: above the vehicle's limit; it "
                "saturates and lags there",
            ))
    return PlanReport(
        mission.name,
        float(airspace_of(mission).margin),
        tuple(phases),
        feas,
        tuple(sorted(findings, key=lambda f: f.severity != FindingSeverity.ERROR)),
    )
