"""The CLI's report: what each generated motion contributes to the JSON
report, timings summed over motions, the summary printed on stdout, and
JSON conversion of numpy values, and the progress lines on stderr.  Plain
dicts in and out (no bpy)."""
from __future__ import annotations

import sys

import numpy as np

PROGRESS_PREFIX = "keypose progress:"   # not "keypose:", the prefix of the one error line


def progress_line(stage, seconds, detail="", *, stream=None):
    """One line on stderr when a stage of the command ends: its time (and what it did)."""
    print(f"{PROGRESS_PREFIX} {stage:<9} {seconds:8.2f} s" + (f"  {detail}" if detail else ""),
          file=stream or sys.stderr, flush=True)


def motion_entry(report):
    keys = ("from", "to", "via", "frames", "segments", "key_poses_passed", "unspecified_types", "transitions",
            "max_joint_jump_m", "foot_skate_m_s", "foot_lock", "blend_mode", "quality_vs_source")
    out = {k: report.get(k) for k in keys}
    out["segments"] = [{"clip": s["clip"], "start": int(s["start"]), "end": int(s["end"]),
                        **({"transition": True} if s.get("transition") else {})} for s in report.get("segments", [])]
    out["key_poses_passed"] = [p["label"] if isinstance(p, dict) else p for p in report.get("key_poses_passed", [])]
    for k in ("action", "start_frame", "natural_frames", "transition_jump_max_m", "transition_cost",
              "transition_cost_s", "foot_lock_warning", "rig_warning", "placement",
              "gap_frames", "end_error_m", "graph_share", "consensus", "mirrored_motion",
              "warnings"):       # from gap_frames on: fills
        if k in report:
            out[k] = report[k]
    return out



def add_timings(report, timings):
    t = report.setdefault("timings_s", {})
    for k in ("search", "synthesis", "write"):
        t[k] = round(t.get(k, 0.0) + float(timings.get(k, 0.0)), 4)



def build_entries(entry) -> dict:
    """The report's ``graph``, ``map`` and ``warnings`` of a built cache entry."""
    st = entry.graph.stats
    graph = {k: (float(st[k]) if k == "threshold" else int(st[k]))
             for k in ("frames", "frames_kept", "nodes", "edges", "transitions", "key_poses",
                       "key_poses_reachable", "threshold", "window")}
    graph.update(types=entry.db.types, reading=entry.data.reading)
    graph["lost_key_poses"] = [entry.db.key_poses[k].label for k in entry.graph.lost_key_poses]
    graph["lost"] = [{k: e[k] for k in ("label", "reason", "window", "threshold")} for e in st.get("lost", [])]
    graph["coverage_goal_met"] = bool(st.get("coverage_goal_met", True))
    lm = entry.maps[None]
    return {"graph": graph, "warnings": list(entry.warnings),
            "map": {"points": int(len(lm)), "stress": float(lm.stress)} if lm is not None else {"points": 0}}


def summary(report, command):
    lines = []
    imp = report.get("import")
    if imp and imp.get("rate"):
        lines.append(f"import: {imp['actions']} clips onto {imp['armature']} at {imp['rate']}")
    if report.get("bake"):
        lines.append(f"bake: {report['bake']['message']}")
    g = report.get("graph")
    if g:
        lines.append(f"graph: {g['frames']} frames ({g['frames_kept']} kept), {g['nodes']} nodes, "
                     f"{g['transitions']} transitions, key poses {g['key_poses_reachable']}/{g['key_poses']} "
                     f"reachable, threshold {g['threshold']:.4g}, window {g['window']}")
        if not g.get("coverage_goal_met", True):
            lines.append(f"WARNING: {len(g.get('lost', []))} key poses are off the graph, more than the "
                         f"automatic threshold's goal allows (each with a fix in the report's warnings)")
    warnings = report.get("warnings", [])
    for w in warnings[:5]:
        lines.append(f"warning: {w}")
    if len(warnings) > 5:
        lines.append(f"  ... {len(warnings) - 5} more warnings in the report")
    m = report.get("map")
    if m and m.get("stress") is not None:
        lines.append(f"map: {m['points']} points, stress {m['stress']:.3f}")
    elif m:
        lines.append("map: none (no key poses)")
    sg = report.get("suggest")
    if sg:
        lines.append(f"suggest: {sg['suggestions']} suggestions from {sg['marked']} marked key poses "
                     f"({sg['unknown']} unknown, {sg['new_types']} possible new types), {sg['written']} written")
    for mo in report.get("motions", [])[:10]:
        if "error" in mo:
            lines.append(f"  {mo['from']} > {mo['to']}: FAILED {mo['error']}")
            continue
        via = "".join(f" > {v}" for v in mo["via"] or [])
        extra = (f", passes unrequested {', '.join(mo['unspecified_types'])} (no path avoids it)"
                 if mo["unspecified_types"] else "")
        lines.append(f"  {mo['from']}{via} > {mo['to']}: {mo['frames']} frames, {mo['transitions']} transitions, "
                     f"max joint jump {mo['max_joint_jump_m']:.3f} m, foot skate {mo['foot_skate_m_s']:.3f} m/s"
                     f"{extra}  [{mo.get('action', '')}]")
        if mo.get("rig_warning"):
            lines.append(f"    warning: {mo['rig_warning']}")
        pl = mo.get("placement") or {}
        if pl.get("target"):
            c = pl.get("correction") or {}
            miss = pl.get("missed") or {}
            flag = (f"UNREACHABLE within the bound (missed by {miss.get('distance_cm', 0):.1f} cm, "
                    f"{abs(miss.get('turn_deg', 0)):.1f} deg), " if pl.get("unreachable") else "")
            lines.append(f"    placed: {flag}"
                         f"corrected {c.get('distance_cm', 0):.1f} cm, {c.get('turn_deg', 0):.1f} deg "
                         f"(largest {c.get('largest_step_cm', 0):.2f} cm, {c.get('largest_turn_deg', 0):.2f} deg a frame)")
    if len(report.get("motions", [])) > 10:
        lines.append(f"  ... {len(report['motions']) - 10} more motions")
    t = report.get("timings_s", {})
    if t:
        lines.append("timings: " + ", ".join(f"{k} {v:.2f}s" for k, v in t.items()))
    for k, v in report.get("files", {}).items():
        lines.append(f"{k}: {v}")
    return "\n".join(lines)



def json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
