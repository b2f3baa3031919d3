"""Interop: a policy exported as ONNX runs in onnxruntime as it runs in torch; metrics as TensorBoard scalars."""
from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from app.cli import main as cli_main
from core.jobs.run_dir import RunDir

DEMO_RUN = Path(__file__).resolve().parents[1] / "resources/demo/runs/target_speed"


def _real_observations(header: dict, n_steps: int = 12) -> np.ndarray:
    """Observations the policy meets: 16 envs from their starts through a few steps of its own actions."""
    from core.rl.checkpoint import load_policy
    from core.rl.config import TrainerConfig
    from core.rl.evaluate import resolve_checkpoint
    from core.rl.trainer import build_env

    cfg = TrainerConfig.from_dict(header["config"], "demo")
    net, _ = load_policy(resolve_checkpoint(RunDir(DEMO_RUN), "latest"))
    env = build_env(cfg, num_envs=16, seed=3)
    try:
        obs, _ = env.reset()
        seen = [obs]
        for _ in range(n_steps):
            with torch.no_grad():
                a = net.mean_action(torch.as_tensor(obs)).numpy()
            obs, *_ = env.step(a)
            seen.append(obs)
    finally:
        env.close()
    return np.concatenate(seen).astype(np.float32)


def test_onnx_policy_matches_the_torch_policy(tmp_path, capsys):
    import onnxruntime as ort

    from core.rl.checkpoint import load_policy
    from core.rl.evaluate import resolve_checkpoint

    out = tmp_path / "models" / "target_speed.onnx"
    assert cli_main(["export", str(DEMO_RUN), "--onnx", str(out), "--checkpoint", "latest"]) == 0
    printed = json.loads(capsys.readouterr().out)
    ckpt = resolve_checkpoint(RunDir(DEMO_RUN), "latest")
    assert printed["checkpoint"] == str(ckpt) and printed["outputs"] == ["action", "pd_target"]
    net, header = load_policy(ckpt)

    obs = _real_observations(header)
    rng = np.random.default_rng(0)
    wild = (rng.normal(size=(32, obs.shape[1])) * 50).astype(np.float32)  # far outside: the normalizer's clip acts
    obs = np.concatenate([obs, wild])
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["obs"]
    action, pd_target = session.run(["action", "pd_target"], {"obs": obs})
    with torch.no_grad():
        expected = net.mean_action(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(action, expected, atol=2e-5, rtol=1e-5)
    assert np.abs(expected).max() > 0.1  # a policy that does something, not zeros matching zeros

    from core.rl.config import TrainerConfig
    from core.rl.trainer import build_env

    env = build_env(TrainerConfig.from_dict(header["config"], "demo"), num_envs=1)
    try:
        np.testing.assert_allclose(pd_target, env.targets(expected), atol=2e-5)
        actuators = [env.model.actuator(i).name for i in range(env.model.nu)]
    finally:
        env.close()
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["smp.format"] == "smp-policy-onnx"
    assert int(meta["smp.iteration"]) == int(header["iteration"]) and meta["smp.task"] == "target_speed"
    assert json.loads(meta["smp.actuators"]) == actuators[:action.shape[1]]
    # one observation at a time, as an engine calls it per character
    one, _ = session.run(None, {"obs": obs[:1]})
    np.testing.assert_allclose(one, expected[:1], atol=2e-5)


def test_export_refuses_bad_requests_with_one_line(tmp_path, capsys):
    assert cli_main(["export", str(DEMO_RUN)]) == 2
    assert "--onnx" in capsys.readouterr().err
    assert cli_main(["export", str(DEMO_RUN), "--onnx", str(tmp_path / "policy.txt")]) == 2
    assert ".onnx" in capsys.readouterr().err
    empty = tmp_path / "empty_run"
    empty.mkdir()
    assert cli_main(["export", str(empty), "--onnx", str(tmp_path / "p.onnx")]) == 2
    err = capsys.readouterr().err
    assert "no checkpoints" in err and str(empty) in err and "Traceback" not in err
    assert cli_main(["export", str(tmp_path / "nowhere"), "--onnx", str(tmp_path / "p.onnx")]) == 2
    assert "no such run folder" in capsys.readouterr().err
    assert cli_main(["export", str(empty), "--tensorboard", str(tmp_path / "tb")]) == 2
    assert "metrics.jsonl" in capsys.readouterr().err
    assert not (tmp_path / "p.onnx").exists()
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    assert cli_main(["export", str(DEMO_RUN), "--onnx", str(a_file / "p.onnx"), "--checkpoint", "latest"]) == 2
    err = capsys.readouterr().err
    assert str(a_file) in err and "Traceback" not in err
    # both asked, the board refused: nothing written, the ONNX model included
    assert cli_main(["export", str(DEMO_RUN), "--onnx", str(tmp_path / "q.onnx"), "--tensorboard", str(a_file)]) == 2
    assert "is a file" in capsys.readouterr().err and not (tmp_path / "q.onnx").exists()

    # a failed export leaves the model already there as it was
    good = tmp_path / "keep.onnx"
    good.write_bytes(b"an earlier model")
    broken = tmp_path / "broken_run"
    shutil.copytree(DEMO_RUN, broken)
    ckpt = RunDir(broken).latest_checkpoint()
    ckpt.write_bytes(ckpt.read_bytes()[:1000])
    assert cli_main(["export", str(broken), "--onnx", str(good), "--checkpoint", "latest"]) == 2
    assert str(ckpt) in capsys.readouterr().err
    assert good.read_bytes() == b"an earlier model"


def _scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_train_writes_tensorboard_scalars_equal_to_its_metrics(tmp_path, capsys):
    from core.rl.cli import train_main
    from core.rl.tensorboard_log import scalar_tag

    cfg = tmp_path / "exp.toml"
    cfg.write_text(f'out = "{tmp_path / "run"}"\ntask = "target_speed"\nreward = "none"\nnum_envs = 4\n'
                   'rollout_steps = 8\niterations = 2\nthreads = 1\n[ppo]\nactor_hidden = [16]\n'
                   'critic_hidden = [16]\n')
    assert train_main(cfg, tensorboard=True) == 0
    assert train_main(cfg, ["iterations=3"], tensorboard=True) == 0  # resumed: the board goes on with it
    rows = RunDir(tmp_path / "run").metrics()
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    board = _scalars(tmp_path / "run" / "tensorboard")
    for field in ("sps", "samples", "reward_task_mean", "critic_loss", "time_update", "kl"):
        got = board[scalar_tag(field)]
        assert [s for s, _ in got] == [1, 2, 3], (field, got)
        want = [float(r[field]) for r in rows]
        assert all(math.isclose(v, w, rel_tol=1e-6, abs_tol=1e-6) for (_, v), w in zip(got, want)), (field, got, want)
    assert scalar_tag("time_update") == "time/update" and scalar_tag("critic_loss") == "ppo/critic_loss"

    # after the fact, from the rows: the same scalars in a folder of one's choosing, never over another board
    capsys.readouterr()
    assert cli_main(["export", str(tmp_path / "run"), "--tensorboard", str(tmp_path / "tb")]) == 0
    assert json.loads(capsys.readouterr().out)["rows"] == 3
    again = _scalars(tmp_path / "tb")
    assert again[scalar_tag("sps")] == board[scalar_tag("sps")]
    assert cli_main(["export", str(tmp_path / "run"), "--tensorboard", str(tmp_path / "tb")]) == 2
    assert "already holds TensorBoard event files" in capsys.readouterr().err


def test_a_resumed_board_hides_the_rows_its_run_lost(tmp_path):
    """A run killed past its last checkpoint resumes there: the rows after it are written again,
    and TensorBoard shows the new ones only (the new event file purges from its first step)."""
    from core.rl.tensorboard_log import TensorBoardLog, scalar_tag

    with TensorBoardLog(tmp_path / "tb") as log:
        for i in range(1, 6):
            log.write({"iteration": i, "sps": float(i)})
    with TensorBoardLog(tmp_path / "tb") as log:
        for i in range(4, 7):
            log.write({"iteration": i, "sps": 100.0 + i})
    assert _scalars(tmp_path / "tb")[scalar_tag("sps")] == [(1, 1.0), (2, 2.0), (3, 3.0), (4, 104.0), (5, 105.0),
                                                            (6, 106.0)]
    # nothing is written for a run that never starts, and a folder that cannot be one is told
    TensorBoardLog(tmp_path / "never").close()
    assert not (tmp_path / "never").exists()
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    from core.files import SaveError
    with pytest.raises(SaveError, match="blocker"):
        TensorBoardLog(blocker / "tb").write({"iteration": 1, "sps": 1.0})
