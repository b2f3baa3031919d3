"""The command line: one parser, a sub-command per job, errors shown as one clear line.

Headless commands import only core/ (and viewers/ for offscreen rendering), so they run
on machines without a display. With no command, the studio window opens.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from core.errors import SMPError


def _motion_info(args: argparse.Namespace) -> int:
    from core.motion.info import describe

    for f in args.files:
        print(describe(Path(f), retarget_map=args.map))
    return 0


def _motion_convert(args: argparse.Namespace) -> int:
    from core.motion.loaders import load_any
    from core.motion.storage import save_motion
    from core.motion.deepmimic import save_deepmimic

    m = load_any(args.file, retarget_map=args.map)
    if args.fps:
        m = m.resampled(args.fps)
    out = Path(args.out)
    if out.suffix.lower() in (".txt", ".json"):
        save_deepmimic(m, out)
    elif out.suffix.lower() == ".npz":
        save_motion(m, out)
    else:
        raise SMPError(f"--out {out}: unknown output type; use .npz (SMP motion) or .txt (DeepMimic)")
    print(f"wrote {out} ({m.num_frames} frames at {m.fps:g} Hz)")
    return 0


def _motion_view(args: argparse.Namespace) -> int:
    from core.motion.loaders import load_any

    m = load_any(args.file, retarget_map=args.map)
    if args.out:
        from viewers.offscreen import render_motion

        written = render_motion(m, Path(args.out), width=args.width, height=args.height,
                                fps=args.fps, seconds=args.seconds)
        print(f"wrote {written}")
        return 0
    from app.motion_window import show_motion

    return show_motion(m)


def _studio(args: argparse.Namespace) -> int:
    try:
        from app.studio import run_studio
    except ImportError:
        from app.motion_window import show_default_motion
        return show_default_motion()
    return run_studio(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="main.py", description="SMP Studio: score-matching motion priors "
                                "for physics-based characters. With no command, opens the studio.")
    sub = p.add_subparsers(dest="command")

    motion = sub.add_parser("motion", help="inspect, convert and view motion clips")
    msub = motion.add_subparsers(dest="motion_command", required=True)
    info = msub.add_parser("info", help="print a summary of motion files")
    info.add_argument("files", nargs="+")
    info.add_argument("--map", help="retarget map (TOML) for BVH files; guessed from the skeleton if omitted")
    info.set_defaults(func=_motion_info)
    conv = msub.add_parser("convert", help="convert a clip (DeepMimic, BVH, .npz) to .npz or DeepMimic text")
    conv.add_argument("file")
    conv.add_argument("--out", required=True, help="output file: .npz or .txt")
    conv.add_argument("--fps", type=float, help="resample to this frame rate")
    conv.add_argument("--map", help="retarget map (TOML) for BVH input")
    conv.set_defaults(func=_motion_convert)
    view = msub.add_parser("view", help="play a clip kinematically in a window, or render it offscreen")
    view.add_argument("file")
    view.add_argument("--out", help="render offscreen instead: a folder for PNG frames, or a .mp4/.png file")
    view.add_argument("--width", type=int, default=640)
    view.add_argument("--height", type=int, default=480)
    view.add_argument("--fps", type=float, default=30.0)
    view.add_argument("--seconds", type=float, help="length to render (default: the whole clip)")
    view.add_argument("--map", help="retarget map (TOML) for BVH input")
    view.set_defaults(func=_motion_view)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    try:
        if func is None:
            return _studio(args)
        return int(func(args) or 0)
    except SMPError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
