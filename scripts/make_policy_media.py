"""A policy as people look at it: an MP4 and a contact sheet of one episode, for docs/.

    python scripts/make_policy_media.py runs/train/target_speed_cpu [--checkpoint latest] [--seconds 4]

Plays the run's checkpoint deterministically from its env's initial state (the studio's
playback: app.policy_player), records the character's poses, and writes
``docs/policy_<run>.mp4`` (app.policy_video, with the task's markers) and
``docs/policy_<run>.png`` (viewers.offscreen.contact_sheet: one row per second, seen from the
side). Episodes that end early (a fall) restart, as in the studio; each restart is marked in the
sheet's row labels. Needs a GL context: run under ``xvfb-run -a`` on a machine without a display.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

CONTROL_HZ = 30.0


def rollout_motion(checkpoint: Path, seconds: float, seed: int = 0):
    """The played poses as Motions (one per episode) and the episode lengths in steps."""
    from app.policy_player import PolicyPlayer
    from core.character.mujoco_pose import qpos_to_pose
    from core.motion.motion import Motion

    player = PolicyPlayer(checkpoint, seed=seed, with_prior=False)
    spec = player.env.spec
    nq = player.env.scene.char_nq
    episodes, frames = [], [player.qpos()[:nq].copy()]
    for _ in range(int(round(seconds * CONTROL_HZ))):
        s = player.step()
        if s.done:
            episodes.append(frames)
            frames = [player.qpos()[:nq].copy()]
        else:
            frames.append(s.qpos[:nq].copy())
    episodes.append(frames)
    motions = []
    for i, ep in enumerate(e for e in episodes if len(e) > 1):
        rp, rq, jq = qpos_to_pose(spec, np.asarray(ep))
        motions.append(Motion(fps=CONTROL_HZ, root_pos=rp, root_rot=rq, joint_rot=jq, name=f"episode {i + 1}"))
    return motions, [len(e) - 1 for e in episodes]


def main(argv: list[str] | None = None) -> int:
    from core.errors import SMPError
    from core.jobs.run_dir import RunDir
    from core.rl.evaluate import resolve_checkpoint

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="training run folder")
    ap.add_argument("--checkpoint", default="latest", help="'best', 'latest' or a checkpoint file")
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--out", default=str(ROOT / "docs"), help="folder for the MP4 and PNG")
    a = ap.parse_args(argv)
    run = RunDir(a.run)
    try:
        ckpt = resolve_checkpoint(run, a.checkpoint)
        from app.policy_video import render_policy
        from core.rl.checkpoint import load_checkpoint
        from viewers.offscreen import contact_sheet

        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        name = run.path.name
        mp4 = render_policy(ckpt, out / f"policy_{name}.mp4", seconds=a.seconds)
        motions, lengths = rollout_motion(ckpt, a.seconds)
        # which checkpoint the sheet shows: a run's media are often made after it trained on
        iteration = load_checkpoint(ckpt)[0].get("iteration")
        at = f"iteration {iteration}, " if iteration is not None else ""
        rows = [(f"{at}{m.name}: {m.num_frames - 1} steps", m) for m in motions[:4]]  # the sheet adds the duration
        png = contact_sheet(rows, out / f"policy_{name}.png", frames_per_row=8, cell_width=150, cell_height=200)
    except SMPError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{ckpt}: episodes of {lengths} steps in {a.seconds:g} s\n  {mp4}\n  {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
