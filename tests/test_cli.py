"""The headless CLI as a user runs it: real subprocesses, one-line errors, nothing half-written."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def run(*args, cwd=ROOT, env=None):
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([sys.executable, str(ROOT / "main.py"), *args], cwd=cwd, capture_output=True,
                          text=True, timeout=240, env=e)


def test_motion_info_convert_round_trip(shared_data, tmp_path):
    walk = shared_data / "motions/deepmimic/motions/humanoid3d_walk.txt"
    r = run("motion", "info", str(walk))
    assert r.returncode == 0, r.stderr
    assert "39 at 30" in r.stdout and "loop wrap" in r.stdout
    out = tmp_path / "walk.npz"
    r = run("motion", "convert", str(walk), "--out", str(out))
    assert r.returncode == 0, r.stderr
    r = run("motion", "info", str(out))
    assert r.returncode == 0 and "39 at 30" in r.stdout
    bvh = shared_data / "motions/bandai_namco/data/dataset-1_walk_happy_001.bvh"
    r = run("motion", "convert", str(bvh), "--out", str(tmp_path / "happy.txt"), "--fps", "30")
    assert r.returncode == 0, r.stderr
    from core.motion.deepmimic import load_deepmimic
    m = load_deepmimic(tmp_path / "happy.txt")
    assert m.num_frames > 100 and abs(m.fps - 30) < 1e-3


def test_bad_input_is_one_clear_line_and_keeps_old_output(tmp_path):
    bad = tmp_path / "broken.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n")
    out = tmp_path / "out.npz"
    out.write_bytes(b"previous good file")
    r = run("motion", "convert", str(bad), "--out", str(out))
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and "broken.bvh" in r.stderr and "line 4" in r.stderr
    assert "Traceback" not in r.stderr
    assert out.read_bytes() == b"previous good file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.bvh", "out.npz"]


def test_failed_save_leaves_the_last_good_file(tmp_path, monkeypatch):
    from core.files import SaveError, atomic_write_bytes

    target = tmp_path / "clip.npz"
    atomic_write_bytes(target, b"good")

    def boom(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(SaveError, match="No space left"):
        atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"good"
    assert [p.name for p in tmp_path.iterdir()] == ["clip.npz"]


def test_motion_view_renders_offscreen(shared_data, tmp_path):
    walk = shared_data / "motions/deepmimic/motions/humanoid3d_walk.txt"
    out = tmp_path / "frames"
    r = run("motion", "view", str(walk), "--out", str(out), "--seconds", "0.3", "--width", "160", "--height", "120")
    assert r.returncode == 0, r.stderr
    frames = sorted(out.glob("*.png"))
    assert len(frames) >= 9
    import imageio.v3 as iio
    img = iio.imread(frames[0])
    assert img.shape[:2] == (120, 160) and np.asarray(img).std() > 5


def test_one_writer_per_run_folder(tmp_path):
    """A second process training into the same folder is refused with a clear message."""
    from core.files import FolderBusyError, folder_lock

    with folder_lock(tmp_path / "run", "a test"):
        r = subprocess.run([sys.executable, "-c", "import sys; sys.path.insert(0, %r)\n"
                            "from core.files import folder_lock\n"
                            "with folder_lock(%r): pass" % (str(ROOT), str(tmp_path / "run"))],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode != 0 and "FolderBusyError" in r.stderr and "already running" in r.stderr
    with folder_lock(tmp_path / "run"):  # released: free again
        pass
    with pytest.raises(FolderBusyError):
        with folder_lock(tmp_path / "x"):
            with folder_lock(tmp_path / "x"):
                pass


def test_cli_reference_is_current(monkeypatch):
    """docs/cli.md is generated from the parser; regenerate it when the CLI changes."""
    from script_helpers import load_script

    monkeypatch.setenv("COLUMNS", "100")
    mod = load_script("make_cli_docs")
    assert (ROOT / "docs/cli.md").read_text() == mod.render(), "run: python scripts/make_cli_docs.py"


def test_lock_holder_clears_temp_files_left_by_a_killed_save(tmp_path):
    from core.files import folder_lock

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    stale = [run / ".metrics.jsonl.abc.tmp", run / "checkpoints" / ".iter_000004.safetensors.xyz.tmp"]
    for p in stale:
        p.write_bytes(b"half a file")
    keep = run / "checkpoints" / "iter_000003.safetensors"
    keep.write_bytes(b"good")
    with folder_lock(run):
        assert not any(p.exists() for p in stale) and keep.read_bytes() == b"good"


def test_embedded_clips_are_named_without_a_path():
    """A fresh clone has the pybullet wheel's DeepMimic clips; ``embedded:`` names them."""
    r = run("motion", "info", "embedded:humanoid3d_walk.txt")
    assert r.returncode == 0, r.stderr
    assert "name        walk" in r.stdout and "smp_humanoid_v1" in r.stdout
    r = run("motion", "info", "embedded:humanoid3d_nope.txt")
    assert r.returncode != 0 and "humanoid3d_nope.txt" in r.stderr and "Traceback" not in r.stderr


def test_prior_classifier_trains_a_style_classifier_and_refuses_an_unlabelled_dataset(tmp_path):
    """`prior classifier` writes the file `eval --style-classifier` reads; clips without styles: one line."""
    ds = tmp_path / "styled.toml"
    ds.write_text('name = "two styles"\n'
                  '[[clips]]\nfile = "embedded:humanoid3d_walk.txt"\nstyle = "strolling"\n'
                  '[[clips]]\nfile = "embedded:humanoid3d_run.txt"\nstyle = "hurrying"\n')
    out = tmp_path / "clf.safetensors"
    r = run("prior", "classifier", "--dataset", str(ds), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "2 styles" in r.stdout and str(out) in r.stdout
    from core.eval.style_classifier import StyleClassifier
    assert sorted(StyleClassifier.load(out).styles) == ["hurrying", "strolling"]

    plain = tmp_path / "plain.toml"
    plain.write_text('name = "no styles"\n[[clips]]\nfile = "embedded:humanoid3d_walk.txt"\n')
    r = run("prior", "classifier", "--dataset", str(plain), "--out", str(tmp_path / "other.safetensors"))
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "plain.toml" in r.stderr
    assert "style" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "other.safetensors").exists()
    for body, says in (('[[clips]]\nfile = "embedded:humanoid3d_walk.txt"\nstyle = "strolling"\n'
                        '[[clips]]\nfile = "embedded:humanoid3d_run.txt"\n', "have none, the first: "),
                       ('[[clips]]\nfile = "embedded:humanoid3d_walk.txt"\nstyle = "strolling"\n',
                        "at least two styles")):
        part = tmp_path / "part.toml"
        part.write_text('name = "part"\n' + body)
        r = run("prior", "classifier", "--dataset", str(part), "--out", str(tmp_path / "other.safetensors"))
        assert r.returncode == 2 and "part.toml" in r.stderr and says in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
