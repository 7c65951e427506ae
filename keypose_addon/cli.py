"""Headless command line for KeyPose Motion Graph.

    python -m keypose_addon.cli COMMAND [options]                 (bpy as a module)
    blender -b [file.blend] --python keypose_addon/cli.py -- COMMAND [options]

Commands:
  import-bvh  BVH files/folder onto one armature (+ key-pose JSON markers); --out saves the .blend
  build       read the armature's actions + markers, build the motion graph and latent map
  generate    --from KEY --to KEY [--via KEY ...] [--frames N] [--shortest]; or --all-pairs
              (one motion per ordered pair of key-pose types).  KEY: a marker name, or a type
              (its first marker; with --all-pairs its first key pose the graph kept).
              --from-frame ACTION:FRAME / --to-frame ACTION:FRAME start or end on the pose of
              any action's frame (a later frame of the same action: fill the gap between)
  bake        deform bones as Blender plays them onto a plain FK copy (new actions; or --bake on build)
  suggest     --out FILE.json [--min-confidence X]: key poses proposed at the extremes of the motion,
              typed from the marked ones, as a key-pose JSON (+ confidence) to review and feed back
  demo        sample_blends/fighter.blend -> out/demo.blend, latent_map.png, motion_graph.png,
              demo_contact_sheet.png, demo.bvh, report.json (stance > punch > kick > guard)

Input: --blend FILE, or --bvh-dir DIR [--keyposes JSON] [--scale auto|N], or the file Blender
was started with.  Output: --out FILE.blend, --report FILE.json, --map FILE.png, --bvh PATH
(a file; a folder with --all-pairs).  Errors: exit code 2 and one line on stderr.

The commands call the same functions as the operators (pipeline.build_for_scene,
pipeline.generate_for_scene, bvh_import.import_bvh).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback

if __package__ in (None, ""):
    # run as a script (blender --python keypose_addon/cli.py): import the package
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    __package__ = "keypose_addon"  # noqa: A001
    import keypose_addon  # noqa: F401

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from . import cli_report, dependencies  # noqa: E402
from . import register as register_addon  # noqa: E402

# The rest of the add-on imports scipy / scikit-learn: only once they pass the
# check, so that run() can report a broken stack as one line.
if dependencies.problem() is None:
    from . import (bake_ops, bvh_import, cli_options, compat, gapfill_ops, pipeline, placement_scene,  # noqa: E402
                   scene_read, suggest_ops)
    from .core.placement import Target  # noqa: E402
    from .core import pictures  # noqa: E402
    from .core.progress import Progress  # noqa: E402
    from .core.synthesis import BLEND_MODES, DEFAULT_BLEND_MODE  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEMO_SEQUENCE = ("stance", "punch", "kick", "guard")


class CLIError(Exception):
    """A user error: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise CLIError(f"{self.prog}: {message}")


def _placement_opts(sp):
    pg = sp.add_argument_group("placement")
    pg.add_argument("--start-at", choices=("here", "source"), default=None,
                    help="start where the armature stands at the current frame, or where the start key pose "
                         "was captured (default: the panel's setting, source)")
    pg.add_argument("--target-empty", metavar="NAME",
                    help="reach the end key pose at this object (its origin; its X axis: the facing)")
    pg.add_argument("--target", nargs="+", type=float, metavar="X Y [HEADING_DEG]",
                    help="reach the end key pose at floor point X Y, facing HEADING_DEG (counter-clockwise "
                         "from +X) when given")


def _parser():
    p = _Parser(prog="keypose", description=__doc__.split("\n\n")[0],
                epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    def inputs(sp):
        g = sp.add_argument_group("input")
        g.add_argument("--blend", help="open this .blend first")
        g.add_argument("--bvh-dir", help="import this folder of BVH files onto one armature")
        g.add_argument("--keyposes", help="key-pose JSON for --bvh-dir ({file: [{frame, type}]})")
        g.add_argument("--scale", default="auto", help="BVH scale: auto (centimetres -> 0.01) or a number")
        g.add_argument("--importer", default="keypose", type=str.lower, choices=("keypose", "blender"),
                       help="BVH importer: keypose (fast, strict; default) or blender (Blender's own)")
        cli_options.add_rate_argument(g)
        g.add_argument("--armature", help="armature object (default: the panel's, else the only one)")

    def common(sp, graph=True):
        inputs(sp)
        o = sp.add_argument_group("output")
        o.add_argument("--out", help="save the .blend here")
        o.add_argument("--report", help="write the JSON report here")
        o.add_argument("--quiet", action="store_true", help="no summary on stdout, no progress on stderr")
        if graph:
            o.add_argument("--map", help="write the latent map PNG here")
            gg = sp.add_argument_group("motion graph")
            cli_options.add_window_arguments(gg)
            gg.add_argument("--threshold", type=float, default=None,
                            help="transition threshold (default: automatic)")
            bake_ops.add_cli_flag(gg)

    sp = sub.add_parser("import-bvh", help="import BVH clips onto one armature")
    sp.add_argument("files", nargs="*", help="BVH files (or use --bvh-dir)")
    common(sp, graph=False)

    common(sub.add_parser("build", help="build the motion graph"))
    bake_ops.add_cli_command(sub, common)

    def gen_opts(sp):
        sp.add_argument("--frames", type=int, default=None, help="frames of each segment")
        sp.add_argument("--shortest", action="store_true",
                        help="plain shortest path (do not avoid unrequested key-pose types)")
        cli_options.add_generation_time_arguments(sp)
        sp.add_argument("--no-foot-lock", dest="foot_lock", action="store_false",
                        help="do not hold planted feet (foot locking is on by default)")
        sp.add_argument("--blend-mode", choices=BLEND_MODES, default=None,
                        help=f"transition blending (default {DEFAULT_BLEND_MODE})")
        sp.add_argument("--output-mode", choices=("active", "nla"), default=None,
                        help="assign as active action or NLA strip (default: active; NLA for --all-pairs)")
        sp.add_argument("--bvh", help="export the result as BVH (a folder for --all-pairs)")

    sp = sub.add_parser("generate", help="generate motion between key poses")
    sp.add_argument("--from", dest="from_key", help="start key pose (marker name or type)")
    sp.add_argument("--to", dest="to_key", help="end key pose (marker name or type)")
    sp.add_argument("--via", action="append", default=[], help="key pose visited on the way (repeatable)")
    sp.add_argument("--all-pairs", action="store_true", help="one motion per ordered pair of types")
    sp.add_argument("--from-frame", metavar="ACTION:FRAME",
                    help="start at the pose of this frame of any action (its 1/3 s before leads in)")
    sp.add_argument("--to-frame", metavar="ACTION:FRAME",
                    help="end on the pose of this frame of any action (a later frame of the --from-frame "
                         "action: fill the frames between, --frames defaults to all of them)")
    _placement_opts(sp)
    gen_opts(sp)
    common(sp)

    sp = sub.add_parser("suggest", help="suggest key poses; write them as a key-pose JSON")
    inputs(sp)
    sp.add_argument("--out", dest="suggest_out", required=True,
                    help="write the suggestions here (key-pose JSON, each entry with a confidence)")
    sp.add_argument("--min-confidence", type=float, default=0.0, help="leave out less confident suggestions")
    sp.add_argument("--min-spacing", type=float, default=None, help="least seconds between two suggestions")
    sp.add_argument("--report", help="write the JSON report here")
    sp.add_argument("--quiet", action="store_true", help="no summary on stdout")

    sp = sub.add_parser("demo", help="the sample fighter demo into out/")
    sp.add_argument("--out-dir", default=os.path.join(ROOT, "out"), help="folder for the demo files")
    sp.add_argument("--sequence", nargs="+", default=list(DEMO_SEQUENCE), help="key poses of the demo")
    gen_opts(sp)
    common(sp)
    return p


# ---------------------------------------------------------------------------
def _check_dependencies():
    """Before anything uses the core: a broken scipy / scikit-learn is one line, exit 2."""
    problem = dependencies.problem()
    if problem:
        raise CLIError(problem)


def _ensure_registered():
    _check_dependencies()
    if not hasattr(bpy.types.Scene, "keypose"):
        register_addon()


def _scale(text):
    if str(text).lower() == "auto":
        return "AUTO"
    try:
        return float(text)
    except ValueError:
        raise CLIError(f"--scale must be 'auto' or a number, not {text!r}") from None


def _load_inputs(args, report):
    """Open / import what the arguments name; returns the armature."""
    t = time.perf_counter()
    if args.blend:
        if not os.path.isfile(args.blend):
            raise CLIError(f"--blend: no such file: {args.blend}")
        try:
            bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.blend))
        except RuntimeError as exc:   # not a .blend, or a damaged one
            raise CLIError(f"--blend: cannot open {args.blend}: {_op_message(exc)}") from None
    _ensure_registered()
    scene = bpy.context.scene
    settings = scene.keypose
    files = list(getattr(args, "files", []) or [])
    if args.bvh_dir or files:
        if args.keyposes and not os.path.isfile(args.keyposes):
            raise CLIError(f"--keyposes: no such file: {args.keyposes}")
        if not args.blend:
            bpy.ops.wm.read_homefile(use_empty=True)
            _ensure_registered()
            scene = bpy.context.scene
            settings = scene.keypose
        result = bvh_import.import_bvh(scene, [args.bvh_dir] if args.bvh_dir else files,
                                       scale=_scale(args.scale), keyposes=args.keyposes,
                                       importer=args.importer.upper(), fps=cli_options.parse_fps(args.fps))
        if not args.quiet:
            cli_report.progress_line("import", time.perf_counter() - t, f"{len(result.actions)} actions, "
                                     f"{len(result.markers)} markers ({result.importer})")
        scene_read.use_imported_armature(settings, result.armature)
        report["import"] = {"armature": result.armature.name, "importer": result.importer, "actions": len(result.actions),
                            "markers": len(result.markers), "scale": result.scale, "warnings": result.warnings,
                            "fps": result.fps, "rate": result.rate,
                            "resampled": [r.describe() for r in result.resampled]}
        report["_bvh_scale"], report["_keyed"] = result.scale, (result.armature, result.keyed)
    elif args.keyposes:
        raise CLIError("--keyposes needs --bvh-dir")
    report.setdefault("timings_s", {})["import"] = round(time.perf_counter() - t, 3)
    obj = None
    if args.armature:
        obj = bpy.data.objects.get(args.armature)
        if obj is None or obj.type != 'ARMATURE':
            raise CLIError(f"--armature: no armature object named {args.armature!r}")
    elif settings.armature is not None:
        obj = settings.armature
    else:
        arms = [o for o in scene.objects if o.type == 'ARMATURE' and scene_read.armature_actions(o)]
        if not arms:
            raise CLIError("no armature with actions in the scene (use --blend or --bvh-dir)")
        if len(arms) > 1:
            raise CLIError(f"several armatures ({', '.join(o.name for o in arms)}): choose one with --armature")
        obj = arms[0]
    if settings.armature != obj:
        settings.armature = obj
        settings.actions.clear()
    if not len(settings.actions):
        scene_read.sync_actions(settings, obj)
    cli_options.apply_time_settings(args, scene, settings)
    cli_options.apply_fill_setting(args, scene)
    if getattr(args, "threshold", None) is not None:
        if not (np.isfinite(args.threshold) and args.threshold > 0):
            raise CLIError(f"--threshold must be a positive number (m^2 per weighted point), not {args.threshold}")
        settings.auto_threshold = False
        settings.threshold = args.threshold
    return obj


def _op_message(exc) -> str:
    """The report text of a failed Blender operator (its RuntimeError)."""
    text = " ".join(str(exc).split())
    return text[len("Error: "):] if text.startswith("Error: ") else text


def _build(obj, report, quiet=False):
    progress = Progress(on_stage=None if quiet else cli_report.progress_line)
    # the import's keys as written: the build need not read them back (not after --bake: another armature)
    imported, keyed = report.pop("_keyed", (None, None))
    entry = pipeline.build_for_scene(bpy.context.scene, obj, progress=progress, keyed=keyed if imported == obj else None)
    progress.end()
    report.update(cli_report.build_entries(entry))
    report.setdefault("timings_s", {}).update({k: round(v, 4) for k, v in entry.timings.items()})
    return entry


def _export_bvh(obj, action, path, bvh_scale):
    """Export the frames of ``action`` (as it plays on ``obj``) with Blender's exporter."""
    scene = bpy.context.scene
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    for o in scene.objects:
        o.select_set(o == obj)
    bpy.context.view_layer.objects.active = obj
    start, end = (int(round(f)) for f in action.frame_range)
    compat.ensure_bvh_io()
    result = bpy.ops.export_anim.bvh(filepath=os.path.abspath(path), frame_start=start, frame_end=end,
                                     global_scale=1.0 / (bvh_scale or 1.0), rotate_mode='NATIVE',
                                     root_transform_only=False)
    if 'FINISHED' not in result:
        raise CLIError(f"BVH export to {path} failed")


def _first_reachable(entry, kind):
    for k, kp in enumerate(entry.db.key_poses):
        if kp.type == kind and entry.graph.key_pose_edge[k] >= 0:
            return kp.label
    return kind


def _cli_target(args, db):
    """The end target of --target-empty / --target (None: the panel's)."""
    if args.target_empty and args.target:
        raise CLIError("give --target-empty or --target, not both")
    if args.target_empty:
        ob = bpy.data.objects.get(args.target_empty)
        if ob is None:
            names = ", ".join(o.name for o in bpy.data.objects if o.type == 'EMPTY')[:200]
            raise CLIError(f"no object named {args.target_empty!r} (Empties: {names or 'none'})")
        return placement_scene.target_from_matrix(db, ob.matrix_world, 'BOTH', ob.name)
    if args.target:
        if len(args.target) not in (2, 3):
            raise CLIError(f"--target takes X Y [HEADING_DEG], not {len(args.target)} numbers")
        try:
            return Target.make(args.target[:2], args.target[2] if len(args.target) == 3 else None, name="--target")
        except ValueError as exc:
            raise CLIError(str(exc)) from None
    return None


def _generate(args, obj, entry, report):
    scene = bpy.context.scene
    end_target = _cli_target(args, entry.db)
    if (end_target or args.start_at) and (args.all_pairs or args.from_frame or args.to_frame):
        raise CLIError("--start-at/--target/--target-empty work with --from/--to (not --all-pairs, --from-frame, "
                       "--to-frame)")
    mode = (args.output_mode or ("nla" if args.all_pairs else "active")).upper()
    motions = report.setdefault("motions", [])
    if args.all_pairs:
        if args.from_key or args.to_key or args.via or args.from_frame or args.to_frame:
            raise CLIError("--all-pairs takes no --from/--to/--via/--from-frame/--to-frame")
        types = entry.db.types
        if len(types) < 2:
            raise CLIError(f"--all-pairs needs at least two key-pose types, found {types}")
        if args.bvh and os.path.exists(args.bvh) and not os.path.isdir(args.bvh):
            raise CLIError("--bvh must be a folder with --all-pairs")
        requests = [([_first_reachable(entry, a), _first_reachable(entry, b)], f"{a}_to_{b}")
                    for a in types for b in types if a != b]
    elif args.from_frame or args.to_frame:
        if args.via:
            raise CLIError("--via does not combine with --from-frame/--to-frame")
        try:
            action, rep = gapfill_ops.generate_cli(scene, obj, from_frame=args.from_frame, to_frame=args.to_frame,
                                                   from_key=args.from_key, to_key=args.to_key,
                                                   frames=args.frames, mode=mode)
        except ValueError as exc:
            raise CLIError(str(exc).splitlines()[0]) from None
        motions.append(cli_report.motion_entry(rep))
        if args.bvh:
            _export_bvh(obj, action, args.bvh, report.get("_bvh_scale", 1.0))
        return action, []
    else:
        if not (args.from_key and args.to_key):
            raise CLIError("generate needs --from and --to (or --all-pairs)")
        requests = [([args.from_key, *args.via, args.to_key], None)]
    start = scene.frame_current
    failures = []
    last_action = None
    for keys, tag in requests:
        try:
            action, rep, _ = pipeline.generate_for_scene(
                scene, keys, obj=obj, frames=args.frames, avoid_unspecified=not args.shortest, mode=mode,
                start_frame=start, transition_cost=args.transition_cost, foot_lock=args.foot_lock,
                blend_mode=args.blend_mode, start_at=args.start_at, end_target=end_target)
        except ValueError as exc:
            if not args.all_pairs:
                raise CLIError(str(exc).splitlines()[0]) from None
            failures.append(f"{' > '.join(keys)}: {exc}")
            motions.append({"from": keys[0], "to": keys[-1], "via": keys[1:-1], "error": str(exc)})
            continue
        cli_report.add_timings(report, rep.get("timings_s", {}))
        motions.append(cli_report.motion_entry(rep))
        last_action = action
        if args.all_pairs:
            start = int(action.frame_range[1]) + 10   # results one after another on the results track
        if args.bvh:
            path = os.path.join(args.bvh, f"{tag}.bvh") if tag else args.bvh
            _export_bvh(obj, action, path, report.get("_bvh_scale", 1.0))
    if failures:
        report["failures"] = failures
    return last_action, failures


# ---------------------------------------------------------------------------
def _demo(args, report):
    out = os.path.abspath(args.out_dir)
    os.makedirs(out, exist_ok=True)
    if not args.blend and not args.bvh_dir:
        args.blend = os.path.join(ROOT, "sample_blends", "fighter.blend")
    obj = _load_inputs(args, report)
    entry = _build(obj, report, args.quiet)
    scene = bpy.context.scene
    seq = list(args.sequence)
    try:
        action, rep, entry = pipeline.generate_for_scene(
            scene, seq, obj=obj, frames=args.frames, avoid_unspecified=not args.shortest,
            mode=(args.output_mode or "active").upper(), transition_cost=args.transition_cost,
            foot_lock=args.foot_lock, blend_mode=args.blend_mode)
    except ValueError as exc:
        raise CLIError(str(exc).splitlines()[0]) from None
    cli_report.add_timings(report, rep.get("timings_s", {}))
    report["motions"] = [cli_report.motion_entry(rep)]
    files = {}
    files["latent_map"] = os.path.join(out, "latent_map.png")
    img = pictures.render_map(entry.maps[None], entry.db, size=512,
                            sequence=[pipeline.resolve_key(entry, k) for k in seq],
                            start=pipeline.resolve_key(entry, seq[0]), end=pipeline.resolve_key(entry, seq[-1]),
                            reachable=entry.graph)
    pictures.write_png(files["latent_map"], img)
    files["motion_graph"] = os.path.join(out, "motion_graph.png")
    pictures.write_png(files["motion_graph"], pictures.render_graph(entry.graph, entry.db, path=entry.last_paths))
    files["contact_sheet"] = os.path.join(out, "demo_contact_sheet.png")
    pictures.write_png(files["contact_sheet"], pictures.contact_sheet(entry.db, entry.last_motion))
    files["bvh"] = os.path.join(out, "demo.bvh")
    _export_bvh(obj, action, files["bvh"], report.get("_bvh_scale", 1.0))
    files["blend"] = os.path.join(out, "demo.blend")
    scene.frame_start, scene.frame_end = (int(round(f)) for f in action.frame_range)
    bpy.ops.wm.save_as_mainfile(filepath=files["blend"], copy=True)
    files["report"] = os.path.join(out, "report.json")
    report["files"] = files
    if not args.report:
        args.report = files["report"]
    return action


def run(argv) -> int:
    # first: the parser names the core's defaults, which a broken stack cannot import
    _check_dependencies()
    parser = _parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    report: dict = {"command": args.command, "blender": bpy.app.version_string}
    t0 = time.perf_counter()
    failures = []
    if args.command == "demo":
        _demo(args, report)
    else:
        if args.command == "import-bvh" and not (args.bvh_dir or args.files):
            raise CLIError("import-bvh needs BVH files or --bvh-dir")
        obj = _load_inputs(args, report)
        if args.command == "bake" or getattr(args, "bake", False):
            obj = bake_ops.cli_bake(args, obj, report)
        if args.command == "suggest":
            suggest_ops.cli_suggest(args, obj, report)
        if args.command in ("build", "generate"):
            entry = _build(obj, report, args.quiet)
            if args.command == "generate":
                _action, failures = _generate(args, obj, entry, report)
            if args.map and entry.maps[None] is None:
                report.setdefault("warnings", []).append(f"--map: no key poses to map, {args.map} not written")
            elif args.map:
                pictures.write_png(args.map, pictures.render_map(entry.maps[None], entry.db, size=512,
                                                                 reachable=entry.graph))
    if getattr(args, "out", None):
        os.makedirs(os.path.dirname(os.path.abspath(args.out)) or ".", exist_ok=True)
        try:
            bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(args.out), copy=True)
        except RuntimeError as exc:
            raise CLIError(f"--out: cannot save {args.out}: {_op_message(exc)}") from None
    report["timings_s"]["total"] = round(time.perf_counter() - t0, 3)
    report.pop("_bvh_scale", None)
    report.pop("_keyed", None)
    if args.report:
        os.makedirs(os.path.dirname(os.path.abspath(args.report)) or ".", exist_ok=True)
        with open(args.report, "w", encoding="utf-8") as fh:
            json.dump(report, fh, indent=1, default=cli_report.json_default)
    if not args.quiet:
        print(cli_report.summary(report, args.command))
    if failures:
        print(f"keypose: {len(failures)} of {len(report['motions'])} motions failed; first: {failures[0]}",
              file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    """Entry point; returns the exit code (0 ok, 1 some motions failed, 2 bad input)."""
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    try:
        return run(argv)
    except SystemExit as exc:          # --help
        return int(exc.code or 0)
    except (CLIError, ValueError, OSError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        print(f"keypose: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("keypose: interrupted", file=sys.stderr)
        return 130
    except Exception:  # noqa: BLE001 - a bug: say so and exit (an exception left to bpy's exit hangs)
        traceback.print_exc()
        print("keypose: internal error (a bug; the traceback above says where)", file=sys.stderr)
        return 3


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # Blender (blender --python) keeps running after the script: quit with the code.
    # bpy as a module can hang or crash in its exit handlers: leave at once.
    os._exit(code)
