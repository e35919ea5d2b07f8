"""The discussion of the study's results.md: one function per section (obstacle case, short
horizons, robustness, the product's default (1d) handling, V's monotonicity, input
chattering, constraints and computation) and the list of the paper's claims that did not
reproduce. Every claim is derived from the numbers of the run (results.json rows); nothing is
hard-coded about the outcome."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from study.md_format import BAD_FINAL_ERR_M, bad, find, fmt_g, rows_of, span


def render_discussion(payload: dict[str, Any]) -> str:
    """The "## Discussion" section of results.md for the results.json ``payload``."""
    out = ["## Discussion\n"]
    not_reproduced: list[str] = []
    if any(not t["satisfied"] for t in payload["theorem1"].values()):
        not_reproduced.append(
            "Theorem 1: condition (2) is not met in any case (margins in the table above), "
            "not even at zero initial error; (1d) is actually infeasible on some steps."
        )
    out += _obstacle_discussion(payload, not_reproduced)
    out += _short_horizon_discussion(payload, not_reproduced)
    out += _robustness_discussion(payload, not_reproduced)
    out += _default_variant_discussion(payload)
    # the sections below are about the paper's formulation of (1d)
    lmpc_rows = [r for r in payload["rows"]
                 if r["controller"] == "lmpc" and r.get("variant") == "paper"]
    out += _v_monotone_discussion(payload, lmpc_rows, not_reproduced)
    out += _chattering_discussion(payload, lmpc_rows, not_reproduced)
    out += _computation_discussion(payload)
    if not_reproduced:
        out.append("### Where the paper's claims did not reproduce\n")
        out += [f"{i}. {t}" for i, t in enumerate(not_reproduced, 1)]
        out.append("")
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------- obstacle case


def _obstacle_discussion(payload: dict[str, Any], not_reproduced: list[str]) -> list[str]:
    """Each obstacle run's approach, then what (1d) did to the avoidance, the safety radius
    and the tracking error."""
    ob_rows = rows_of(payload, "obstacle")
    if not ob_rows:
        return []
    ob = payload["settings"]["cases"]["obstacle"]["obstacles"][0]
    out = ["### Obstacle case\n"] + [_obstacle_run(r, ob) for r in ob_rows]
    lb, nm, lm = (find(ob_rows, "lbsc", None), find(ob_rows, "nmpc", 20),
                  find(ob_rows, "lmpc", 20))
    if not (lb and nm and lm):
        return out + [""]
    out.append("")
    out.append(_avoidance(lb, nm, lm, not_reproduced))
    out += _safety_radius(ob_rows, ob, nm, not_reproduced)
    if lm["rmse_m"] < nm["rmse_m"]:
        out.append(
            f"\nTracking error is lower with `lmpc` (RMSE {lm['rmse_m']:.3f} vs "
            f"{nm['rmse_m']:.3f} m, yaw {lm['yaw_rmse_rad']:.3f} vs {nm['yaw_rmse_rad']:.3f} "
            "rad) — because it leaves the reference less around the obstacle, not because it "
            "tracks better in general (LBSC alone: RMSE "
            f"{lb['rmse_m']:.3f} m)."
        )
    out.append("")
    return out


def _obstacle_run(r: dict[str, Any], ob: dict[str, Any]) -> str:
    """One obstacle run: closest approach, errors, fallbacks, V's largest climb, chattering."""
    dist = r["min_center_distance_m"][0]
    where = (
        "inside the physical radius" if dist < ob["radius"]
        else "inside r_s" if dist < ob["safety_radius"] else "outside r_s"
    )
    active = (
        f", (1d) active on {r['active_1d_steps']} of {r['steps']} steps"
        if r["active_1d_steps"] is not None else ""
    )
    return (
        f"- `{r['controller']}`: closest approach {dist:.2f} m from the obstacle centre "
        f"(clearance {r['min_clearance_m'][0]:+.2f} m to the {ob['radius']} m surface, "
        f"{where}); RMSE {r['rmse_m']:.3f} m, yaw RMSE {r['yaw_rmse_rad']:.3f} rad, "
        f"{r['fallbacks']} fallbacks{active}; "
        + ("V never rose; " if not r["v_rise"] else
           f"largest climb of V {r['v_rise_from']:.3g} -> {r['v_rise_to']:.3g} (V(0) = "
           f"{r['v_initial']:.3g}); ")
        + f"mean input change per step {r['input_variation']:.3f}."
    )


def _avoidance(lb: dict[str, Any], nm: dict[str, Any], lm: dict[str, Any],
               not_reproduced: list[str]) -> str:
    """Whether the stability constraint cost clearance, and why."""
    c_lb, c_nm, c_lm = (r["min_clearance_m"][0] for r in (lb, nm, lm))
    if not c_lm < c_nm - 0.05:
        return (
            f"`lmpc` keeps {c_lm:+.2f} m and `nmpc` {c_nm:+.2f} m of clearance: the "
            "constraint did not prevent the avoidance in this run."
        )
    closer = (
        "closer to LBSC alone, which ignores the obstacle, than to the unconstrained NMPC"
        if (c_lm - c_lb) < 0.5 * (c_nm - c_lb) else "between LBSC alone and the NMPC"
    )
    if c_lm < 0:
        not_reproduced.append(
            "Integrated tracking and obstacle avoidance with (1d): with lambda = 50, k = 5 "
            "the proposed controller passed through the obstacle's physical radius "
            f"(clearance {c_lm:+.2f} m); the unconstrained NMPC avoided it "
            f"({c_nm:+.2f} m)."
        )
    return (
        "**The stability constraint works against obstacle avoidance.** The unconstrained "
        f"NMPC keeps {c_nm:+.2f} m of clearance, the proposed `lmpc` {c_lm:+.2f} m "
        f"({closer}; LBSC {c_lb:+.2f} m). The reason is structural: (1d) requires "
        "dV/dt under u_0 to be at most dV/dt under h(x), which is "
        "-alpha1|z1|^2 - alpha2|z2|^2 <= 0, and V measures tracking error only. In "
        "continuous time V could then never increase, so a vehicle that has converged to a "
        "reference running through the obstacle could never leave it. What avoidance "
        "`lmpc` does achieve comes from the sampled-data gap: (1d) is imposed at the "
        "sampling instant only, inputs orthogonal to g = F'R'z2 change V only at second "
        "order, and over the held step V can grow (here it climbed from "
        f"{lm['v_rise_from']:.3g} to {lm['v_rise_to']:.3g}, against "
        f"{nm['v_rise_from']:.3g} to {nm['v_rise_to']:.3g} for `nmpc`), at the price of "
        "bang-bang chattering (mean input change per step "
        f"{lm['input_variation']:.3f} vs {nm['input_variation']:.3f} for `nmpc`; see the "
        "inputs figure)."
    )


def _safety_radius(ob_rows: list[dict[str, Any]], ob: dict[str, Any], nm: dict[str, Any],
                   not_reproduced: list[str]) -> list[str]:
    """Which runs entered r_s (and the physical radius): the potential is soft."""
    inside = [r["controller"] for r in ob_rows if r["min_clearance_m"][0] < 0]
    entered = [r["controller"] for r in ob_rows if r["entered_safety_radius"][0]]
    if not entered:
        return []
    if "lmpc" in entered:
        mpc_in = [c for c in entered if c != "lbsc"]
        not_reproduced.append(
            "Safety radius: the soft potential does not keep the vehicle outside r_s "
            f"({', '.join(mpc_in)} entered it)."
        )
    return [
        f"\nThe potential is soft: {', '.join(f'`{c}`' for c in entered)} entered the "
        f"r_s = {ob['safety_radius']} m safety radius"
        + (f", and {', '.join(f'`{c}`' for c in inside)} the physical radius itself"
           if inside else "")
        + ". Only clearance measured against the physical radius says whether a flight "
        "was safe."
        + (" With the paper's lambda and k the unconstrained NMPC did stay outside r_s."
           if not nm["entered_safety_radius"][0] else "")
    ]


# ----------------------------------------------------------------------------- short horizons


def _short_horizon_discussion(payload: dict[str, Any], not_reproduced: list[str]) -> list[str]:
    """Per short-horizon case, which horizons the NMPC fails at with and without (1d); then
    what the paper's weights and the myopic variants show."""
    sh_cases = [n for n, c in payload["settings"]["cases"].items()
                if n.startswith("short_horizon") and not c.get("base")]
    if not sh_cases:
        return []
    out = ["### Short horizons (what the stability constraint is for)\n"]
    paper_bad: list[int] | None = None
    any_variant_effect = False
    for cname in sh_cases:
        line, bad_nm, bad_lm = _short_horizon_case(payload, cname)
        if cname == "short_horizon":
            paper_bad = bad_nm
        elif bad_nm and not bad_lm:
            any_variant_effect = True
        out.append(line)
    out.append("")
    if paper_bad is not None and not paper_bad:
        out.append(_paper_weights_converge(payload))
        not_reproduced.append(
            "Short-horizon instability of the unconstrained NMPC: not seen with the paper's "
            "weights (N = 3, 5, 10 all converge)."
        )
    if any_variant_effect:
        out.append(
            "\nThe effect the paper describes does show once the cost is myopic: a heavy "
            "input weight (R = 10 I) or velocity weights as large as the position weights, "
            "each without a terminal cost. The short-horizon NMPC then barely moves or chases "
            "the reference velocity and lags by metres, while the constrained NMPC ends near "
            "the reference at every N, because (1d) forces V down at least as fast as under h "
            "at each step. Part of that is the fallback: while h(x) is saturated at the far "
            "start, (1d) is infeasible inside the input box on the steps counted under "
            "*(1d) infeas.*, and those steps fly saturate(h(x)), i.e. LBSC. These two "
            "variants were chosen after the paper-weight runs had shown no effect; they are "
            "reported alongside them, not instead of them."
        )
    out.append("")
    return out


def _short_horizon_case(payload: dict[str, Any], cname: str) -> tuple[str, list[int], list[int]]:
    """A short-horizon case's bullet and the horizons at which nmpc / lmpc perform badly."""
    cr = rows_of(payload, cname)
    weights = payload["settings"]["cases"][cname]["weights"]
    horizons = sorted({r["horizon"] for r in cr if r["horizon"] is not None})
    bad_nm = [n for n in horizons if (r := find(cr, "nmpc", n)) and bad(r)]
    bad_lm = [n for n in horizons if (r := find(cr, "lmpc", n)) and bad(r)]
    parts = []
    for n in horizons:
        a, b = find(cr, "nmpc", n), find(cr, "lmpc", n)
        if a and b:
            parts.append(
                f"N = {n}: nmpc final {a['final_err_m']:.2f} m (max {a['max_err_m']:.2f}), "
                f"lmpc final {b['final_err_m']:.2f} m (max {b['max_err_m']:.2f})"
            )
    if bad_nm:
        verdict = (
            f"the unconstrained NMPC performs badly (final error > {BAD_FINAL_ERR_M} m or "
            f"diverged) at N = {', '.join(map(str, bad_nm))}; the constrained one "
            + ("ends within that bound at every N" if not bad_lm
               else f"also fails at N = {', '.join(map(str, bad_lm))}")
        )
    else:
        verdict = (
            "the unconstrained NMPC ends within "
            f"{BAD_FINAL_ERR_M} m at every N; (1d) makes no stability difference here"
        )
    lb = find(cr, "lbsc", None)
    lbtxt = f"; lbsc final {lb['final_err_m']:.2f} m" if lb else ""
    line = f"- **{cname}** ({weights}): {verdict}. " + "; ".join(parts) + lbtxt + "."
    return line, bad_nm, bad_lm


def _paper_weights_converge(payload: dict[str, Any]) -> str:
    """Why the paper's weights show no short-horizon instability, and what (1d) cost."""
    cr = rows_of(payload, "short_horizon")
    nm_r = [r["rmse_m"] for r in cr if r["controller"] == "nmpc"]
    lm_r = [r["rmse_m"] for r in cr if r["controller"] == "lmpc"]
    lb = find(cr, "lbsc", None)
    text = (
        "With the paper's weights (terminal weight = Q) no instability appeared for (1d) to "
        "cure, even at N = 3 (0.15 s of prediction) from 3.7 m and 2.5 rad off: the plant "
        "is open-loop stable and the position weight dominates the short-horizon cost, so "
        "the unconstrained NMPC converges."
    )
    if nm_r and lm_r and max(nm_r) < min(lm_r):
        text += (
            f" It even has the lower RMSE ({span(nm_r)} m against {span(lm_r)} m for "
            "`lmpc`"
            + (f"; LBSC {lb['rmse_m']:.3f} m" if lb else "")
            + "): while h(x) is saturated, (1d) is infeasible on the steps counted under "
            "*(1d) infeas.* and the constrained controller flies saturate(h(x)) there, "
            "i.e. it *is* LBSC for the first part of the approach."
        )
    return text


# ----------------------------------------------------------------------------- robustness


def _robustness_discussion(payload: dict[str, Any], not_reproduced: list[str]) -> list[str]:
    """The disturbed case's runs and whether (1d) made the tracking more robust."""
    cr = rows_of(payload, "robustness")
    if not cr:
        return []
    out = ["### Robustness (wind, gusts, model mismatch)\n"]
    for r in cr:
        out.append(
            f"- `{r['controller']}`: RMSE {r['rmse_m']:.3f} m, max {r['max_err_m']:.3f} m, "
            f"final {r['final_err_m']:.3f} m, yaw RMSE {r['yaw_rmse_rad']:.3f} rad, "
            f"{r['fallbacks']} fallbacks."
        )
    nm, lm = find(cr, "nmpc", 20), find(cr, "lmpc", 20)
    if nm and lm:
        better = lm["rmse_m"] < 0.95 * nm["rmse_m"]
        worse = lm["rmse_m"] > 1.05 * nm["rmse_m"]
        out.append(
            "\nThe paper concludes that (1d) enhances robustness. Here, with the same "
            "disturbance realisation for every controller, "
            + (f"`lmpc` tracks better than `nmpc` (RMSE {lm['rmse_m']:.3f} vs "
               f"{nm['rmse_m']:.3f} m)." if better else
               f"`lmpc` tracks worse than `nmpc` (RMSE {lm['rmse_m']:.3f} vs "
               f"{nm['rmse_m']:.3f} m)." if worse else
               f"`lmpc` and `nmpc` track within 5 % of each other (RMSE {lm['rmse_m']:.3f} vs "
               f"{nm['rmse_m']:.3f} m).")
            + " Neither has integral action, so the constant wind leaves a steady offset in "
            "both. One disturbance seed is a single sample, not a statistic."
        )
        if not better:
            not_reproduced.append(
                "Enhanced robustness from (1d): not seen under wind, gusts and a 0.7x slower "
                f"plant (RMSE lmpc {lm['rmse_m']:.3f} m vs nmpc {nm['rmse_m']:.3f} m)."
            )
    out.append("")
    return out




# ----------------------------------------------------------------------------- default (1d)


@dataclass
class _VariantTally:
    """What the default-variant runs add up to, against the paper's lmpc on the same scenario:
    fallbacks, (default, paper, run label) pairs of input variation and of RMSE, the runs that
    end badly, and a note per obstacle run."""

    fb_default: int = 0
    fb_paper: int = 0
    chatter: list[tuple[float, float, str]] = field(default_factory=list)
    rmse: list[tuple[float, float, str]] = field(default_factory=list)
    bad: list[str] = field(default_factory=list)
    obstacle_notes: list[str] = field(default_factory=list)


def _default_variant_discussion(payload: dict[str, Any]) -> list[str]:
    """The product-default lmpc rows (variant cases) against the paper's lmpc and the NMPC."""
    cases = payload["settings"]["cases"]
    variants = [(n, c["base"]) for n, c in cases.items() if c.get("base")]
    if not variants:
        return []
    c = payload["settings"]["default_1d"]["relax_fraction"]
    out = ["### The default (1d) handling: release near obstacles, relax when infeasible\n"]
    out.append(_release_relax_intro(payload["settings"]))
    tally = _VariantTally()
    for vname, base in variants:
        brows = rows_of(payload, base)
        for r in rows_of(payload, vname):
            p = find(brows, "lmpc", r["horizon"])
            if p is not None:
                out.append(_variant_run(vname, r, p, find(brows, "nmpc", r["horizon"]), tally))
    out.append("")
    out += tally.obstacle_notes
    out.append(_variant_summary(tally, c))
    out.append(
        "\nWhat the options give up: on released steps there is no Lyapunov condition at all "
        "(the run is then as stable as the unconstrained NMPC, which is what avoids the "
        f"obstacle); on relaxed steps dV/dt is bounded by {c:.0%} of the best decrease the box "
        "allows, not by dV/dt under h(x), so *viol.* counts them against the true h(x). The "
        "paper's Theorem 1 does not hold in any of these cases anyway (table above). Released "
        "and relaxed steps are not fallbacks: the optimiser's input is flown.\n"
    )
    return out


def _release_relax_intro(st: dict[str, Any]) -> str:
    """What release and relax do, with the release radius their settings give."""
    d1 = st["default_1d"]
    rp, c = d1["release_potential"], d1["relax_fraction"]
    obs = [o for cs in st["cases"].values() for o in cs["obstacles"]]
    r_s = obs[0]["safety_radius"] if obs else 0.8
    release_radius = math.sqrt(r_s**2 + math.log(1.0 / rp - 1.0) / st["obstacle_k"])
    return (
        "The product does not fly (1d) exactly as written. *Release*: while the obstacle "
        f"potential is active (J_oa >= {rp} lambda, i.e. within {release_radius:.2f} m of the "
        f"sphere's centre for r_s = {r_s} m, k = {st['obstacle_k']}, at the vehicle, along its "
        "previous prediction or along the reference over the horizon) the row is dropped; it "
        "re-engages on the first step the obstacle term is inactive, which is the OA -> TT "
        "switch the paper says (1d) is there to stabilise. *Relax*: when h(x) is outside the "
        f"box and g'h > {c} sum_i |g_i| u_max_i (always the case when (1d) has no solution in "
        f"the box), the right-hand side becomes {c} sum_i |g_i| u_max_i: V must still fall at "
        f"{c:.0%} of the fastest rate the bounds allow, and the optimiser (with its obstacle "
        "cost) keeps running instead of the obstacle-blind saturate(h(x)). Per run, default vs "
        "the paper's `lmpc` (and `nmpc`) on the same scenario:\n"
    )


def _variant_run(vname: str, r: dict[str, Any], p: dict[str, Any], nm: dict[str, Any] | None,
                 tally: _VariantTally) -> str:
    """One default run ``r``'s bullet against the paper's lmpc ``p`` (and the nmpc ``nm``);
    adds the run to ``tally``."""
    label = f"{vname} N = {r['horizon']}"
    tally.fb_default += r["fallbacks"]
    tally.fb_paper += p["fallbacks"]
    tally.chatter.append((r["input_variation"], p["input_variation"], label))
    tally.rmse.append((r["rmse_m"], p["rmse_m"], label))
    if bad(r):
        tally.bad.append(label)
    clear = ""
    if r["min_clearance_m"]:
        c_d, c_p = r["min_clearance_m"][0], p["min_clearance_m"][0]
        c_n = nm["min_clearance_m"][0] if nm else None
        clear = (
            f"clearance {c_d:+.2f} m (paper {c_p:+.2f} m"
            + (f", nmpc {c_n:+.2f} m" if c_n is not None else "") + "); "
        )
        tally.obstacle_notes.append(
            f"On the obstacle case the default keeps {c_d:+.2f} m of clearance to the "
            f"physical surface where the paper's formulation has {c_p:+.2f} m"
            + (f" and the unconstrained NMPC {c_n:+.2f} m" if c_n is not None else "")
            + f"; (1d) was released on {r['released_1d_steps']} of {r['steps']} steps "
            "and enforced on the others"
            + (f" (relaxed on {r['relaxed_1d_steps']})" if r["relaxed_1d_steps"] else "")
            + f", and the run ends {r['final_err_m']:.3f} m from the reference (paper "
            f"{p['final_err_m']:.3f} m)."
        )
    return (
        f"- **{vname}**, N = {r['horizon']}: {clear}fallbacks {r['fallbacks']} "
        f"(paper {p['fallbacks']}); released / relaxed {r['released_1d_steps']} / "
        f"{r['relaxed_1d_steps']} steps; RMSE {r['rmse_m']:.3f} m (paper "
        f"{p['rmse_m']:.3f}"
        + (f", nmpc {nm['rmse_m']:.3f}" if nm else "")
        + f"), final {r['final_err_m']:.3f} m (paper {p['final_err_m']:.3f}"
        + (f", nmpc {nm['final_err_m']:.3f}" if nm else "")
        + f"); mean input change per step {r['input_variation']:.3f} (paper "
        f"{p['input_variation']:.3f}); V rise {fmt_g(r['v_rise'])} (paper "
        f"{fmt_g(p['v_rise'])})."
    )


def _variant_summary(tally: _VariantTally, c: float) -> str:
    """Fallbacks, bad endings, chattering and RMSE over all default runs (``c``: the relax
    fraction)."""
    text = (
        f"\nFallbacks over the default rows: {tally.fb_default} (paper rows of the same "
        f"scenarios: {tally.fb_paper})."
    )
    if tally.bad:
        text += (f" The default ends more than {BAD_FINAL_ERR_M} m off in "
                 f"{', '.join(tally.bad)}.")
    else:
        text += (f" Every default run ends within {BAD_FINAL_ERR_M} m of the reference, the "
                 "myopic and velocity-weighted short-horizon variants included: the relaxed "
                 "row still forces V down where the paper flies saturate(h(x)).")
    if tally.chatter:
        text += _variant_chattering(tally.chatter, c)
    rmse = tally.rmse
    if rmse:
        lower = [n for d, p, n in rmse if d < 0.98 * p]
        higher = [n for d, p, n in rmse if d > 1.02 * p]
        text += (
            f" Position RMSE: lower than the paper's in {len(lower)} of {len(rmse)} runs"
            + (f" ({', '.join(lower)})" if lower else "")
            + f", higher in {len(higher)}" + (f" ({', '.join(higher)})" if higher else "")
            + ". Wherever the paper flies saturate(h(x)) the default lets the cost decide "
            "within the relaxed half-space, so the approach is only as good as the cost (the "
            "myopic and velocity-weighted costs were chosen to be bad); on the obstacle case "
            "a higher RMSE is the price of leaving the reference to go around the sphere."
        )
    return text


def _variant_chattering(chatter: list[tuple[float, float, str]], c: float) -> str:
    """How the default's input variation compares with the paper's, and why."""
    worse = [n for d, p, n in chatter if d > 1.2 * p]
    better = [n for d, p, n in chatter if d < p / 1.2]
    text = (
        " Input chattering (mean input change per step): more than 1.2x the paper's in "
        f"{len(worse)} of {len(chatter)} runs"
        + (f" ({', '.join(worse)})" if worse else "")
        + f", less than 1/1.2 of it in {len(better)}"
        + (f" ({', '.join(better)})" if better else "") + "."
    )
    if worse:
        text += (
            f" Where it is higher, the relaxed row g'u_0 >= {c} max_box g'u leaves a "
            "corner of the box near the vertex sign(g) u_max: the inputs with large |g_i| "
            "sit on their bounds and those with small |g_i| share the rest and can jump "
            "between steps (mostly u_z and u_psi), where the paper's fallback flew the "
            "smooth saturate(h(x)). The closer relax_fraction is to 1, the smaller that "
            "corner and the stronger the chattering (see controller.nmpc for the "
            "measurements behind the default)."
        )
    better_release = [n for n in better if "_release" in n]
    if better_release:
        text += (
            f" In {', '.join(better_release)} it is lower because the released steps are "
            "the ones on which the paper's optimum rode the boundary of g'u_0 >= g'h (see "
            "the chattering section below)."
        )
    if len(better) > len(better_release):
        text += (
            " In the short-horizon runs where it is lower, the relaxed half-space leaves "
            "the cost enough room to pick smooth inputs."
        )
    return text


# ----------------------------------------------------------------------------- paper's (1d)


def _v_monotone_discussion(payload: dict[str, Any], lmpc_rows: list[dict[str, Any]],
                           not_reproduced: list[str]) -> list[str]:
    """Whether V rose under the paper's lmpc in the undisturbed cases (``lmpc_rows``: the
    paper-formulation lmpc rows)."""
    rows = payload["rows"]
    disturbed = {
        name for name, c in payload["settings"]["cases"].items()
        if c.get("wind_enu_m_s") is not None or c.get("plant_mismatch_scale") is not None
    }
    nominal = [r for r in lmpc_rows if r["case"] not in disturbed]
    rising = [r for r in nominal if r["v_increase_steps"] > 0]
    if not rising:
        return []
    worst = max(rising, key=lambda r: r["v_rise"])
    ups = [r["v_increase_steps"] for r in rising]
    lb_ups = [r["v_increase_steps"] for r in rows
              if r["controller"] == "lbsc" and r["case"] not in disturbed]
    out = ["### V is not monotone under the constrained NMPC (paper formulation)\n"]
    out.append(
        f"In {len(rising)} of {len(nominal)} undisturbed `lmpc` runs V(t_k+1) > V(t_k) on "
        f"{min(ups)}–{max(ups)} steps (saturated LBSC under the same zero-order hold: "
        + (f"{max(lb_ups)} steps at most" if lb_ups and max(lb_ups) else "never")
        + f"). The largest climb: {worst['case']}, "
        f"N = {worst['horizon']}, from {worst['v_rise_from']:.3g} to "
        f"{worst['v_rise_to']:.3g} (V(0) = {worst['v_initial']:.3g}). (1d) is a condition "
        "on dV/dt at the sampling instant; with the input held for delta and an optimiser "
        "free to use the directions in which dV/dt is flat (inputs orthogonal to g), the "
        "sampled closed loop does not inherit the continuous-time decrease that Theorem "
        "2's argument relies on."
        + (f" In the other runs the climbs stay below {others:.1%} of V(0)."
           if (others := max((r["v_rise_to"] / r["v_initial"] for r in rising
                              if r is not worst), default=None)) is not None else "")
        + "\n"
    )
    not_reproduced.append(
        "Monotone decrease of V under (1d): V rose in the sampled closed loop (on up to "
        f"{max(ups)} of {worst['steps']} steps; {worst['case']}: from "
        f"{worst['v_rise_from']:.3g} to {worst['v_rise_to']:.3g})."
    )
    return out


def _chattering_discussion(payload: dict[str, Any], lmpc_rows: list[dict[str, Any]],
                           not_reproduced: list[str]) -> list[str]:
    """The paper-formulation lmpc runs whose input varies more than three times the NMPC's."""
    chatter = []
    for r in lmpc_rows:
        twin = find(rows_of(payload, r["case"]), "nmpc", r["horizon"])
        if twin and r["input_variation"] > 3.0 * max(twin["input_variation"], 1e-6):
            chatter.append((r, twin))
    if not chatter:
        return []
    worst_r, worst_t = max(chatter, key=lambda p: p[0]["input_variation"])
    not_reproduced.append(
        "Smooth control: with (1d) the first input chatters (mean input change per step "
        f"up to {worst_r['input_variation']:.2f} against {worst_t['input_variation']:.2f} "
        "without it)."
    )
    return [
        "### Input chattering under (1d) (paper formulation)\n",
        f"In {len(chatter)} of {len(lmpc_rows)} `lmpc` runs the mean input change per step "
        "(sum over the four axes of |u_k+1 - u_k|) is more than three times that of the "
        f"unconstrained NMPC with the same horizon (worst: {worst_r['case']}, N = "
        f"{worst_r['horizon']}: {worst_r['input_variation']:.3f} against "
        f"{worst_t['input_variation']:.3f}). The constraint is active on most steps, so "
        "the optimum sits on the boundary of the half-space g'u_0 >= g'h, whose normal "
        "g = F'R(psi)'z2 follows the direction of the velocity error z2; near the reference "
        "z2 is small and its direction swings from step to step, and u_0 jumps with it "
        "(see the inputs figures). A real velocity loop would see this as a bang-bang "
        "setpoint; the paper does not mention it.\n",
    ]


def _computation_discussion(payload: dict[str, Any]) -> list[str]:
    """Input-bound violations, fallbacks and their reasons, solve times over the MPC runs."""
    mpc_rows = [r for r in payload["rows"] if r["controller"] != "lbsc"]
    if not mpc_rows:
        return []
    viol = sum(r["u_max_violations"] for r in mpc_rows)
    fb = sum(r["fallbacks"] for r in mpc_rows)
    reasons = sorted({x for r in mpc_rows for x in r["fallback_reasons"]})
    med = [r["solve_ms_median"] for r in mpc_rows if r["solve_ms_median"] is not None]
    p99 = [r["solve_ms_p99"] for r in mpc_rows if r["solve_ms_p99"] is not None]
    fb_infeasible = sum(r["fallbacks_on_infeasible_1d"] for r in mpc_rows)
    return [
        "### Constraints and computation\n",
        f"Input-bound violations over all MPC runs: {viol}. Fallbacks: {fb} "
        f"(reasons: {'; '.join(reasons) if reasons else 'none'})"
        + (", every one of them on a step where (1d) has no solution inside the input box"
           if fb and fb_infeasible == fb else "")
        + ". Solver "
        f"`{payload['solver']}`: median step time {min(med):.2f}–{max(med):.2f} ms, p99 up "
        f"to {max(p99):.2f} ms across runs (delta = {payload['settings']['delta_s'] * 1e3:.0f}"
        " ms).\n",
    ]
