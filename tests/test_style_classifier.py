"""The style classifier: held-out accuracy on real Bandai windows, file round trip, clear errors."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from core.errors import ConfigError, DataError
from core.eval.style_classifier import (ClassifierConfig, StyleClassifier, split_by_time,
                                        train_style_classifier)

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parent.parent
BANDAI = ROOT / "resources" / "datasets" / "styles_bandai.toml"
# Measured: 0.990-0.995 held-out accuracy (1193 windows, time tail of each clip); chance is 1/15.
MIN_VAL_ACCURACY = 0.90


@pytest.fixture(scope="module")
def bandai(shared_data):
    from core.motion.library import load_library

    lib = load_library(BANDAI)
    x, clip, style = lib.windows()
    return lib, x, clip, style


@pytest.fixture(scope="module")
def clf(bandai):
    lib, x, clip, style = bandai
    return train_style_classifier(x, style, clip, lib.styles, ClassifierConfig(epochs=12, threads=1))


def test_split_is_by_time_without_shared_frames():
    clip = np.repeat([0, 1, 2], [100, 50, 5])
    tr, va = split_by_time(clip, 0.2, window=10)
    for c, n in ((0, 100), (1, 50)):
        idx = np.flatnonzero(clip == c)
        assert va[idx].sum() == round(0.2 * n)
        assert idx[tr[idx]].max() + 9 < idx[va[idx]].min()  # no window shares a frame with a val one
    assert tr[clip == 2].all() and not va[clip == 2].any()  # too short to split


def test_the_seed_decides_the_classifier_and_leaves_the_callers_generator(bandai):
    lib, x, clip, style = bandai
    sub = slice(None, None, 20)
    nets = []
    for disturb in (1, 99):
        torch.manual_seed(disturb)
        c = train_style_classifier(x[sub], style[sub], clip[sub], lib.styles, ClassifierConfig(epochs=1, threads=1))
        after = torch.rand(1)
        torch.manual_seed(disturb)
        assert torch.equal(after, torch.rand(1))  # training drew nothing from the caller's generator
        nets.append(c.net.state_dict())
    assert all(torch.equal(nets[0][k], nets[1][k]) for k in nets[0])


def test_heldout_accuracy_on_real_windows(clf, bandai):
    lib = bandai[0]
    m = clf.metrics
    assert m["val_windows"] > 1000 and m["train_windows"] > 4000
    assert m["val_accuracy"] >= MIN_VAL_ACCURACY, m
    assert min(m["val_accuracy_per_style"].values()) >= 0.6, m["val_accuracy_per_style"]
    assert set(m["val_accuracy_per_style"]) == set(lib.styles) and len(lib.styles) == 15


def test_classify_and_file_round_trip(clf, bandai, tmp_path):
    _, x, _, style = bandai
    sub = x[::97]
    labels, p = clf.classify(sub)
    assert p.shape == (len(sub), 15) and np.allclose(p.sum(axis=1), 1.0, atol=1e-5)
    assert labels == [clf.styles[i] for i in p.argmax(axis=1)]
    f = clf.save(tmp_path / "clf.safetensors")
    assert b"pickle" not in f.read_bytes()[:200]
    back = StyleClassifier.load(f)
    assert back.styles == clf.styles and back.metrics["val_accuracy"] == clf.metrics["val_accuracy"]
    np.testing.assert_allclose(back.classify(sub)[1], p, atol=1e-6)
    one = clf.classify(sub[0])[1]  # a single (W, C) window is accepted
    assert one.shape == (1, 15)
    s = clf.styles[int(style[0])]
    assert clf.accuracy(x[:20], s) == clf.accuracy(x[:20], [s] * 20)


def test_style_report_reads_one_style(clf, bandai):
    """The report a styled policy's evaluation writes: real windows of one style read as that style."""
    lib, x, _, style = bandai
    sad = x[style == lib.styles.index("sad")][::5]
    rep = clf.style_report(sad, "sad")
    assert rep["style"] == "sad" and rep["style_windows"] == len(sad)
    assert rep["style_accuracy"] == pytest.approx(clf.accuracy(sad, "sad"))
    assert rep["style_accuracy"] >= 0.9, rep
    assert sum(rep["style_distribution"].values()) == pytest.approx(1.0)
    assert rep["style_distribution"]["sad"] == rep["style_accuracy"]
    assert clf.style_report(sad, "happy")["style_accuracy"] < 0.1  # the same windows judged as another style
    with pytest.raises(ConfigError, match="unknown style 'zombie'"):
        clf.style_report(sad, "zombie")
    with pytest.raises(ValueError, match="no windows"):
        clf.style_report(sad[:0], "sad")


def test_bad_input_gives_clear_errors(clf, bandai, tmp_path):
    _, x, clip, style = bandai
    with pytest.raises(ValueError, match=r"\(N, 10, 114\).*\(4, 9, 114\)"):
        clf.classify(np.zeros((4, 9, 114)))
    with pytest.raises(ValueError, match="NaN"):
        clf.classify(np.full((2, 10, 114), np.nan))
    with pytest.raises(ConfigError, match="unknown style 'zombie'.*active"):
        clf.accuracy(x[:3], "zombie")
    with pytest.raises(ConfigError, match="out of range"):
        clf.style_index(15)
    with pytest.raises(DataError, match="no style label"):
        train_style_classifier(x[:50], np.full(50, -1), clip[:50], ["a", "b"])
    with pytest.raises(DataError, match="at least two styles"):
        train_style_classifier(x[:50], np.zeros(50, int), clip[:50], ["a"])
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(DataError, match="junk.safetensors"):
        StyleClassifier.load(junk)
    from safetensors.torch import save_file
    other = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(3)}, str(other), metadata={"format": "smp-prior"})
    with pytest.raises(DataError, match="expected 'smp-style-classifier'"):
        StyleClassifier.load(other)
    with pytest.raises(DataError, match="not found"):
        StyleClassifier.load(tmp_path / "missing.safetensors")
