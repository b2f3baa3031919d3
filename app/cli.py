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

    out = Path(args.out)
    if out.suffix.lower() not in (".txt", ".json", ".npz"):  # before the clip is read, not after
        raise SMPError(f"--out {out}: unknown output type; use .npz (SMP motion) or .txt (DeepMimic)")
    m = load_any(args.file, retarget_map=args.map)
    if args.fps is not None:  # 0 is not "keep the rate": resampled refuses it with the range
        m = m.resampled(args.fps)
    if out.suffix.lower() in (".txt", ".json"):
        save_deepmimic(m, out)
    else:
        save_motion(m, out)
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


def _prior_train(args: argparse.Namespace) -> int:
    from core.diffusion.cli import parse_overrides, train_cmd

    return train_cmd(args.config, args.dataset, args.out, args.steps, parse_overrides(args.set))


def _prior_sample(args: argparse.Namespace) -> int:
    from core.diffusion.cli import sample_cmd

    return sample_cmd(args.prior, args.out, args.n, args.style, args.cfg, args.sampler, args.steps, args.seed)


def _prior_export(args: argparse.Namespace) -> int:
    from core.diffusion.cli import export_cmd

    return export_cmd(args.prior, args.out)


def _prior_inspect(args: argparse.Namespace) -> int:
    from core.diffusion.cli import inspect_cmd

    return inspect_cmd(args.prior, args.motion, args.out, args.donor)


def _prior_classifier(args: argparse.Namespace) -> int:
    from core.eval.style_classifier import FORMAT, train_from_dataset
    from core.files import check_replaceable

    check_replaceable(args.out, FORMAT, "style classifier")  # before training, not after it
    clf = train_from_dataset(args.dataset)
    clf.save(args.out)
    acc = clf.metrics.get("val_accuracy")
    print(f"style classifier over {len(clf.styles)} styles ({', '.join(clf.styles)}) -> {args.out}"
          + (f"; held-out accuracy {acc:.3f}" if isinstance(acc, float) else ""))
    return 0


def _train(args: argparse.Namespace) -> int:
    from core.rl.cli import train_main

    return train_main(args.config, args.overrides, tensorboard=args.tensorboard)


def _export(args: argparse.Namespace) -> int:
    from core.rl.cli import export_main

    return export_main(args.run, onnx=args.onnx, tensorboard=args.tensorboard, checkpoint=args.checkpoint)


def _eval(args: argparse.Namespace) -> int:
    from core.rl.cli import eval_main

    return eval_main(args.run, checkpoint=args.checkpoint, episodes=args.episodes,
                     style_classifier=args.style_classifier, style=args.style)


def _queue(args: argparse.Namespace) -> int:
    from core.jobs import cli as qcli
    from core.paths import studio_runs_root

    if args.runs is None:  # the studio's queue, wherever the command runs from
        args.runs = str(studio_runs_root())
    return {"add": qcli.add_cmd, "sweep": qcli.sweep_cmd, "list": qcli.list_cmd, "run": qcli.run_cmd}[
        args.queue_command](args)


def _job_options(p: argparse.ArgumentParser) -> None:
    # No defaults here: an option left out takes the experiment's value, or the job's default (JobSpec).
    p.add_argument("--experiment", metavar="TOML", help="start from an experiment config "
                   "(resources/experiments/*.toml, as `train --config` takes); the options below override it")
    p.add_argument("--task", help="task name (target_speed, steering, target_location, ...); "
                   "required without --experiment")
    p.add_argument("--recipe", help="recipe JSON (prior + style/CFG/masks)")
    p.add_argument("--prior", help="prior checkpoint (when no recipe is given)")
    p.add_argument("--style", help="style label for a style prior")
    p.add_argument("--w-prior", type=float, help="weight of the prior reward (default 0.5)")
    p.add_argument("--w-task", type=float, help="weight of the task reward (default 0.5)")
    p.add_argument("--envs", type=int, help="parallel envs (default 64)")
    p.add_argument("--iterations", type=int, help="PPO iterations (default 100)")
    p.add_argument("--seed", type=int, help="random seed (default 0)")
    p.add_argument("--on-ray", action="store_true", help="run this job on the Ray cluster (`queue run --ray`)")
    p.add_argument("--cpus", type=float, default=0.0, help="CPUs to reserve on Ray (0: the worker's threads)")
    p.add_argument("--gpus", type=float, default=0.0, help="GPUs to reserve on Ray")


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

    prior = sub.add_parser("prior", help="train, sample and inspect motion diffusion priors")
    psub = prior.add_subparsers(dest="prior_command", required=True)
    tr = psub.add_parser("train", help="train a prior (resumes when --out already holds one)")
    tr.add_argument("--config", help="prior config TOML (resources/priors/*.toml)")
    tr.add_argument("--dataset", help="dataset file (resources/datasets/*.toml)")
    tr.add_argument("--out", help="output folder")
    tr.add_argument("--steps", type=int, help="total training steps")
    tr.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field (repeatable)")
    tr.set_defaults(func=_prior_train)
    sa = psub.add_parser("sample", help="generate windows and save them as motions")
    sa.add_argument("prior", help="prior checkpoint (folder or prior.safetensors)")
    sa.add_argument("--out", required=True, help="folder for the sampled .npz motions")
    sa.add_argument("--n", type=int, default=16)
    sa.add_argument("--style", help="style label (style priors)")
    sa.add_argument("--cfg", type=float, default=1.0, help="classifier-free guidance weight")
    sa.add_argument("--sampler", choices=("ddpm", "ddim"), default="ddpm")
    sa.add_argument("--steps", type=int, default=10, help="DDIM steps")
    sa.add_argument("--seed", type=int, default=0)
    sa.set_defaults(func=_prior_sample)
    ins = psub.add_parser("inspect", help="SDS loss at each diffusion timestep for a clip and perturbations of it")
    ins.add_argument("prior")
    ins.add_argument("--motion", required=True, help="clip to inspect")
    ins.add_argument("--donor", help="another clip whose root motion is pasted in as one perturbation")
    ins.add_argument("--out", help="folder for the JSON and PNG (default: here)")
    ins.set_defaults(func=_prior_inspect)
    cl = psub.add_parser("classifier", help="train a style classifier on a style-labelled dataset (judges style "
                         "prior samples and styled policies: `eval --style-classifier`)")
    cl.add_argument("--dataset", required=True, help="dataset file whose clips have 'style' labels")
    cl.add_argument("--out", required=True, help="classifier file to write (.safetensors)")
    cl.set_defaults(func=_prior_classifier)
    ex = psub.add_parser("export", help="a frozen copy for sharing: EMA weights only, no optimizer state")
    ex.add_argument("prior", help="prior checkpoint (folder or prior.safetensors)")
    ex.add_argument("--out", required=True, help="destination file or folder")
    ex.set_defaults(func=_prior_export)

    train = sub.add_parser("train", help="train a policy with PPO (+ SMP, AMP or no prior); resumes a run folder")
    train.add_argument("--config", required=True, help="experiment TOML (resources/experiments/*.toml)")
    train.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="override config fields (dotted for [ppo])")
    train.add_argument("--tensorboard", action="store_true",
                       help="also write the metrics as TensorBoard event files into RUN/tensorboard")
    train.set_defaults(func=_train)
    ev = sub.add_parser("eval", help="evaluate a run: normalized task return, success, DTW tracking error")
    ev.add_argument("run", help="run folder")
    ev.add_argument("--checkpoint", default="best", help="'best', 'latest' or a checkpoint file")
    ev.add_argument("--episodes", type=int, default=32)
    ev.add_argument("--style-classifier", metavar="FILE",
                    help="a style classifier (`prior classifier`): also report the policy's style accuracy")
    ev.add_argument("--style", help="the style to judge (default: the run's style, or its recipe's one style)")
    ev.set_defaults(func=_eval)
    xp = sub.add_parser("export", help="a run's policy as ONNX, its metrics as TensorBoard event files")
    xp.add_argument("run", help="run folder")
    xp.add_argument("--onnx", metavar="OUT", help="write the policy (observation normalizer and actor; outputs: "
                    "the mean action and its PD targets) to this .onnx file")
    xp.add_argument("--checkpoint", default="best", help="'best', 'latest' or a checkpoint file (for --onnx)")
    xp.add_argument("--tensorboard", metavar="DIR", help="write every metrics row as TensorBoard scalars into "
                    "this new or empty folder")
    xp.set_defaults(func=_export)

    studio = sub.add_parser("studio", help="open the studio window (the same as no command)")
    studio.add_argument("--ray", metavar="ADDRESS", help="Ray cluster for the queue's ray jobs in this session "
                        "(default: the address last set in the queue panel; e.g. 127.0.0.1:6379)")
    studio.add_argument("--play", metavar="CHECKPOINT", help="start playing a policy checkpoint ('demo': the embedded demo)")
    studio.add_argument("--quit-after", type=float, metavar="SECONDS", help="close the studio after this many seconds "
                        "(scripted screenshots and checks)")
    studio.add_argument("--screenshot", metavar="PNG", help="with --quit-after: save the window to this file first")
    studio.set_defaults(func=_studio)

    queue = sub.add_parser("queue", help="the training queue without a window (shared with the studio)")
    queue.add_argument("--runs", default=None,
                       help="runs folder holding queue.json (default: the studio's, $SMP_RUNS_DIR or runs/studio "
                            "in the project, from any folder)")
    qsub = queue.add_subparsers(dest="queue_command", required=True)
    qa = qsub.add_parser("add", help="queue one training job")
    _job_options(qa)
    qs = qsub.add_parser("sweep", help="queue styles x seeds")
    _job_options(qs)
    qs.add_argument("--styles", nargs="*", default=[], help="styles to sweep (none: the job's one style)")
    qs.add_argument("--seeds", nargs="*", type=int, default=[], help="seeds to sweep (none: the job's one seed)")
    qsub.add_parser("list", help="list the jobs and their states")
    qr = qsub.add_parser("run", help="run queued jobs until every job is finished, failed or cancelled")
    qr.add_argument("--ray", metavar="ADDRESS", help="Ray cluster for jobs queued with --on-ray (e.g. 127.0.0.1:6379)")
    qr.add_argument("--max-concurrent", type=int, help="local jobs at once")
    qr.add_argument("--poll-seconds", type=float, default=1.0)
    queue.set_defaults(func=_queue)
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
