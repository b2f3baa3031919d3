"""scripts/diagnose_falls.py: each episode's start beside its end, on a tiny GSI run."""
from __future__ import annotations

import json

import numpy as np
import pytest

from core.rl.evaluate import evaluate
from core.rl.trainer import train
from tests.script_helpers import load_script
from tests.test_rl import _cfg, _save_tiny_prior


def test_fall_diagnosis_replays_the_evaluation(tmp_path, capsys):
    """Its episodes are the evaluation's own (same starts, actions and endings): the fall share and
    the return equal what ``main.py eval`` reports, and every record holds a finite start state."""
    diag = load_script("diagnose_falls")
    tiny_prior = str(_save_tiny_prior(tmp_path / "prior.safetensors"))
    cfg = _cfg(tmp_path / "run", prior=tiny_prior, state_init="gsi", gsi_size=8, iterations=1, episode_seconds=1.0)
    train(cfg)
    # seed 3: this untrained policy's episodes end every way (falls on an arm or a thigh, blow-ups, time-outs)
    records, second = diag.diagnose(cfg.out, "latest", episodes=6, seed=3)
    ev = evaluate(cfg.out, checkpoint="latest", episodes=6, seed=3, write=False)
    assert len(records) == ev["episodes"] == 6 and second == 30
    assert np.mean([r["fall"] for r in records]) == pytest.approx(ev["fall_rate"])
    assert np.mean([r["return"] for r in records]) == pytest.approx(ev["normalized_task_return"])
    for r in records:
        assert 1 <= r["length"] <= 30 and 1.2 <= r["goal_speed"] <= 6.8
        assert all(np.isfinite(r[k]) for k in ("root_height", "root_speed", "pelvis_up_z", "max_joint_speed"))
        assert r["fall_body"] is None or (r["fall"] and r["fall_body"] not in ("left_foot", "right_foot"))
        assert not (r["fall"] and r["blew_up"])
    assert any(r["fall_body"] for r in records) and 0 < ev["fall_rate"] < 1, records
    out = tmp_path / "falls.json"
    assert diag.main([cfg.out, "--checkpoint", "latest", "--episodes", "6", "--seed", "3", "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == records
    printed = capsys.readouterr().out
    assert "6 episodes" in printed and "root_speed" in printed


def test_fall_diagnosis_names_a_missing_run(tmp_path, capsys):
    diag = load_script("diagnose_falls")
    assert diag.main([str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "nothing" in err and "Traceback" not in err
