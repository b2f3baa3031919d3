"""MotionLibrary: dataset files (TOML and YAML), weights, labels, mirroring, clear errors."""
import numpy as np
import pytest

from core.errors import DataError
from core.motion.library import load_library


def test_toml_and_yaml_datasets(shared_data, tmp_path):
    toml = tmp_path / "ds.toml"
    toml.write_text('name = "mix"\n'
                    '[[clips]]\nfile = "data:motions/deepmimic/motions/humanoid3d_walk.txt"\nweight = 3\n'
                    'content = "walk"\nmirror = true\n'
                    '[[clips]]\nfile = "data:motions/bandai_namco/data/dataset-1_walk_happy_001.bvh"\n'
                    'map = "bandai_namco"\nstyle = "happy"\ncontent = "walk"\n')
    lib = load_library(toml)
    assert lib.name == "mix" and len(lib.clips) == 3  # the walk and its mirror image, plus the BVH
    np.testing.assert_allclose(lib.weights, np.array([3, 3, 1]) / 7)
    assert lib.styles == ["happy"]
    x, clip_ids, style_ids = lib.windows()
    assert x.shape[1:] == (10, 114) and len(x) == len(clip_ids) == len(style_ids)
    assert set(style_ids[clip_ids == 2]) == {0} and set(style_ids[clip_ids == 0]) == {-1}
    idx, t = lib.sample(np.random.default_rng(0), 1000)
    assert np.all(t >= 0) and np.all(t <= np.array([lib.clips[i].motion.duration for i in idx]))
    assert abs(np.mean(idx == 2) - 1 / 7) < 0.05

    yaml = tmp_path / "ds.yaml"
    yaml.write_text("name: y\nclips:\n  - file: data:motions/deepmimic/motions/humanoid3d_run.txt\n    weight: 1\n")
    assert load_library(yaml).clips[0].motion.fps == 30.0


@pytest.mark.parametrize("text, needle", [
    ("clips = []", "non-empty"),
    ('[[clips]]\nfile = "x.txt"\nweight = -1\n', "weight"),
    ('[[clips]]\nfile = "x.txt"\ncolour = "red"\n', "colour"),
    ('bogus = 1\n[[clips]]\nfile = "x.txt"\n', "bogus"),
    ("[[clips]\n", "TOML"),
    ('[[clips]]\nfile = "missing.txt"\n', "not found"),
])
def test_bad_dataset_files(tmp_path, text, needle):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(DataError) as e:
        load_library(p)
    assert needle in str(e.value) and ("bad.toml" in str(e.value) or "missing.txt" in str(e.value))
