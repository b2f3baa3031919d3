"""Why do a run's episodes fall? Each evaluation episode's start state beside how it ended.

Run: python scripts/diagnose_falls.py RUN [--checkpoint latest] [--episodes 128] [--reference DATASET.toml]
     [--out FILE.json]

Plays the checkpoint as ``main.py eval`` does (mean actions, the run's own state init and seed),
and for every episode records its start state (root height, speed, heading error, pelvis
tilt, lowest geom, the speed of the fastest joint), the task's goal at the start, when it ended
and, for a fall, the first body that touched the floor. It prints the early falls (within a
second) beside the episodes that lived, feature by feature, so a start-state problem (GSI states
the policy cannot carry on from) shows apart from a policy that stumbles later.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from core.errors import SMPError  # noqa: E402
from core.files import atomic_write_text  # noqa: E402
from core.geom import quat  # noqa: E402


def start_features(env, ids: np.ndarray) -> dict[str, np.ndarray]:
    """What each env's freshly reset state looks like (the frame right after the reset)."""
    f = env.frame.select(ids)
    up = quat.rotate(f.body_rot[:, 0], np.broadcast_to([0.0, 0.0, 1.0], (len(ids), 3)))[:, 2]
    fwd = quat.rotate(f.body_rot[:, 0], np.broadcast_to([1.0, 0.0, 0.0], (len(ids), 3)))
    heading = np.degrees(np.arctan2(fwd[:, 1], fwd[:, 0]))
    qv = env._states[ids]
    vs = env.scene.qvel_index()
    joint_v = qv[:, vs.start + 6:vs.start + env.scene.char_nv]  # the character's dofs after its root's 6
    return {"root_height": f.body_pos[:, 0, 2], "head_height": f.body_pos[:, env._head, 2],
            "root_speed_x": f.root_vel[:, 0], "root_speed": np.linalg.norm(f.root_vel[:, :2], axis=1),
            "root_spin": np.linalg.norm(f.root_ang, axis=1), "pelvis_up_z": up,
            "heading_deg": heading, "lowest_body": f.body_pos[:, :, 2].min(axis=1),
            "max_joint_speed": np.abs(joint_v).max(axis=1)}


def diagnose(run: str, checkpoint: str = "latest", episodes: int = 128, seed: int = 12345,
             reference: str | None = None) -> tuple[list[dict], int]:
    """Every episode's record (start features, goal, length, fall, first body down, task return)
    and the number of control steps in a second."""
    from core.jobs.run_dir import RunDir
    from core.rl.checkpoint import load_policy
    from core.rl.config import TrainerConfig
    from core.rl.evaluate import gsi_init, resolve_checkpoint
    from core.rl.trainer import build_env, reference_init

    path = resolve_checkpoint(RunDir(run), checkpoint)
    net, header = load_policy(path)
    cfg = TrainerConfig.from_dict(header["config"], str(path))
    torch.set_num_threads(cfg.torch_threads)
    n = min(cfg.num_envs, episodes)
    env = build_env(cfg, num_envs=n, seed=seed)
    if reference:
        cfg.motion_dataset = reference
        env.state_init = reference_init(cfg, env)
    elif cfg.state_init == "gsi":
        env.state_init = gsi_init(cfg, env, seed)
    elif cfg.state_init == "reference":
        env.state_init = reference_init(cfg, env)

    touched: list[np.ndarray | None] = [None]
    fell = env._fell

    def fell_and_record(f):  # the contacts of the frame that ended an episode, before its reset
        touched[0] = None if f.floor_contact is None else f.floor_contact & ~env.allowed_contact
        return fell(f)

    env._fell = fell_and_record
    obs, _ = env.reset(seed=seed)
    start = starts(env, np.arange(n))
    per_env = -(-episodes // n)
    count = np.zeros(n, dtype=int)
    length = np.zeros(n, dtype=int)
    task_sum = np.zeros(n)
    records = []
    names = env.spec.body_names
    try:
        for _ in range((per_env + 1) * env.max_steps):
            if (count >= per_env).all():
                break
            with torch.no_grad():
                a = net.mean_action(torch.as_tensor(obs)).clamp(-1, 1).numpy()
            obs, r, term, trunc, info = env.step(a)
            length += 1
            task_sum += r
            done = np.flatnonzero(term | trunc)
            for i in done:
                if count[i] < per_env:
                    body = None  # None for a fall: the head went below its height before anything touched
                    if info["fall"][i] and touched[0] is not None and touched[0][i].any():
                        body = names[int(np.flatnonzero(touched[0][i])[0])]
                    records.append({**start[i], "length": int(length[i]), "fall": bool(info["fall"][i]),
                                    "fall_body": body, "blew_up": bool(info["nonfinite"][i]), "return": float(task_sum[i] / env.max_steps)})
                count[i] += 1
            if len(done):  # the finished envs' new start states are this step's frame rows
                for i, rec in zip(done, starts(env, done)):
                    start[i] = rec
                length[done], task_sum[done] = 0, 0.0
    finally:
        env.close()
    return records, round(1.0 / env.dt)


def starts(env, ids: np.ndarray) -> list[dict]:
    """Start features and the task's speed goal (if it has one) of envs ``ids`` as reset."""
    feats = start_features(env, ids)
    goal = env.task.speed_goal(env.frame)
    return [{**{k: float(v[j]) for k, v in feats.items()},
             "goal_speed": None if goal is None else float(goal[0][i])} for j, i in enumerate(ids)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--checkpoint", default="latest")
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--reference", metavar="DATASET.toml",
                    help="start from states of these mocap clips (RSI) instead of the run's own state init")
    ap.add_argument("--out", help="write every episode's record here as JSON")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    try:
        records, second = diagnose(args.run, args.checkpoint, args.episodes, args.seed, args.reference)
    except SMPError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    path = args.run
    early = [r for r in records if r["fall"] and r["length"] <= second]
    late = [r for r in records if r["fall"] and r["length"] > second]
    lived = [r for r in records if not r["fall"]]
    blew = sum(r["blew_up"] for r in records)
    print(f"{path}: {len(records)} episodes; {len(early)} fell within 1 s, {len(late)} later, {len(lived)} lived "
          f"({blew} of them ended by a simulation blow-up); "
          f"return {np.mean([r['return'] for r in records]):.3f}")
    bodies: dict[str, int] = {}
    for r in early + late:
        key = r["fall_body"] or "none (the head went low first)"
        bodies[key] = bodies.get(key, 0) + 1
    print("falls by the first body on the floor:", ", ".join(f"{k} {v}" for k, v in sorted(bodies.items(), key=lambda kv: -kv[1])))
    keys = [k for k in records[0] if k not in ("length", "fall", "fall_body", "blew_up", "return")] if records else []
    print(f"{'start feature':>18} | {'fell <1 s':>16} | {'fell later':>16} | {'lived':>16}   (median [10%, 90%])")
    for k in keys:
        cells = []
        for group in (early, late, lived):
            vals = np.array([g[k] for g in group if g[k] is not None], dtype=float)
            cells.append(f"{np.median(vals):6.2f} [{np.percentile(vals, 10):5.2f},{np.percentile(vals, 90):5.2f}]"
                         if len(vals) else f"{'-':>16}")
        print(f"{k:>18} | " + " | ".join(f"{c:>16}" for c in cells))
    if args.out:
        atomic_write_text(Path(args.out), json.dumps(records, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
