"""Style accuracy in evaluation: a style classifier judging the windows a policy's own motion makes."""
import json

import numpy as np
import pytest

from core.rl.trainer import train
from test_rl import _cfg


def test_evaluate_reports_style_accuracy_of_the_policys_windows(tmp_path, monkeypatch):
    """``evaluate(style_classifier=...)`` judges the windows the policy's own motion makes, none of them
    reaching back past a reset (those repeat the reset state), and refuses what it cannot judge."""
    from core.errors import ConfigError, DataError, MismatchError
    from core.eval import style_classifier as sc
    from core.rl.evaluate import STYLE_STRIDE, evaluate

    rng = np.random.default_rng(0)
    x = rng.normal(size=(240, 10, 114))
    x[120:] += 0.5  # two separable made-up styles
    clf = sc.train_style_classifier(x, np.repeat([0, 1], 120), np.repeat([0, 1], 120), ["calm", "wild"],
                                    sc.ClassifierConfig(epochs=2, threads=1))
    clf_path = clf.save(tmp_path / "clf.safetensors")
    cfg = _cfg(tmp_path / "run", reward="none", iterations=1, episode_seconds=2.0)
    train(cfg)
    seen = []
    real_report = sc.StyleClassifier.style_report
    monkeypatch.setattr(sc.StyleClassifier, "style_report",
                        lambda self, w, want: seen.append(np.array(w)) or real_report(self, w, want))
    out = evaluate(cfg.out, episodes=4, num_envs=2, style_classifier=clf_path, style="wild")
    assert out["style"] == "wild" and 0.0 <= out["style_accuracy"] <= 1.0
    assert sum(out["style_distribution"].values()) == pytest.approx(1.0)
    w = seen[0]
    assert out["style_windows"] == len(w) > 0
    assert out["style_accuracy"] == pytest.approx(clf.accuracy(w, "wild"))  # the report is of these windows
    assert len(w) <= out["episodes"] * out["episode_length"] / STYLE_STRIDE + 2
    # A window that reached back past a reset would start with copies of the reset state.
    assert (np.abs(w[:, 1] - w[:, 0]).max(axis=1) > 1e-6).all()
    assert json.loads((tmp_path / "run" / "eval.json").read_text())["style_accuracy"] == out["style_accuracy"]

    with pytest.raises(ConfigError, match="not trained towards one style.*--style"):
        evaluate(cfg.out, episodes=2, num_envs=2, style_classifier=clf_path, write=False)
    with pytest.raises(DataError, match=r"clf.safetensors.*does not know the style 'sad'.*calm, wild"):
        evaluate(cfg.out, episodes=2, num_envs=2, style_classifier=clf_path, style="sad", write=False)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(DataError, match="junk.safetensors"):
        evaluate(cfg.out, episodes=2, num_envs=2, style_classifier=junk, style="wild", write=False)
    with pytest.raises(DataError, match="cannot read"):  # a folder given for the file
        evaluate(cfg.out, episodes=2, num_envs=2, style_classifier=tmp_path, style="wild", write=False)
    with pytest.raises(ConfigError, match="needs a style classifier"):
        evaluate(cfg.out, episodes=2, num_envs=2, style="wild", write=False)
    short = sc.train_style_classifier(x[:, :8], np.repeat([0, 1], 120), np.repeat([0, 1], 120), ["calm", "wild"],
                                      sc.ClassifierConfig(epochs=1, threads=1)).save(tmp_path / "short.safetensors")
    with pytest.raises(MismatchError, match=r"short.safetensors.*8 x 114.*10 x 114"):
        evaluate(cfg.out, episodes=2, num_envs=2, style_classifier=short, style="wild", write=False)
    # A classifier knows the frame of the windows it learned from (heading unless said), and
    # refuses a run whose windows are in the other one.
    assert sc.StyleClassifier.load(clf_path).frame == "heading"
    clf.frame = "world"
    world = clf.save(tmp_path / "world.safetensors")
    assert sc.StyleClassifier.load(world).frame == "world"
    with pytest.raises(MismatchError, match=r"world.safetensors.*'world'-frame windows.*'heading'-frame.*global_obs = false"):
        evaluate(cfg.out, episodes=2, num_envs=2, style_classifier=world, style="wild", write=False)


def test_run_style_follows_what_training_rewarded(tmp_path):
    """A recipe's one whole-body style is the run's style (a config refuses ``style`` beside a recipe);
    a composition has none."""
    from core.prior.recipe import Recipe, masked, style, uncond
    from core.rl.evaluate import run_style

    assert run_style(_cfg(tmp_path / "a", style="sad")) == "sad"
    assert run_style(_cfg(tmp_path / "b")) is None
    one = tmp_path / "one.json"
    Recipe(prior="p", root=style("happy")).save(one)
    assert run_style(_cfg(tmp_path / "c", recipe=str(one))) == "happy"
    mix = tmp_path / "mix.json"
    Recipe(prior="p", root=masked([(["upper"], style("happy"))], rest=uncond())).save(mix)
    assert run_style(_cfg(tmp_path / "d", recipe=str(mix))) is None
