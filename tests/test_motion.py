"""Motion: DeepMimic loading, round trips, mirroring, resampling and ground contact."""
import json

import numpy as np
import pytest

from core.character.humanoid import humanoid
from core.errors import DataError
from core.motion.deepmimic import load_deepmimic, save_deepmimic
from core.motion.loaders import load_any
from core.motion.storage import load_motion_npz, save_motion

DM_CLIPS = ["walk", "jog", "run", "spinkick", "cartwheel", "backflip", "crawl", "getup_faceup",
            "getup_facedown", "jump", "kick", "punch", "roll", "sideflip", "spin", "dance_a", "dance_b",
            "dance_spin", "stealthy_walk", "zombie_walk"]


def dm_path(root, name):
    sub = "long" if name.startswith("long_walk") else "motions"
    return root / "motions/deepmimic" / sub / f"humanoid3d_{name}.txt"


@pytest.mark.parametrize("name", DM_CLIPS + ["long_walk1", "long_walk2", "long_walk3"])
def test_every_deepmimic_clip_loads(shared_data, name):
    m = load_deepmimic(dm_path(shared_data, name))
    assert m.num_frames > 10 and m.fps > 10
    assert np.isfinite(m.root_pos).all()
    # Standing height of the pelvis is about 0.88 m; a clip that starts in a crouch or lying
    # down is still well below 1.2 m, so this catches a wrong up axis.
    assert 0.05 < np.median(m.root_pos[:, 2]) < 1.2


@pytest.mark.parametrize("name", ["walk", "jog", "run"])
def test_planted_foot_touches_the_floor(shared_data, name):
    """Wherever the lowest foot is planted it is within 3 cm of the floor.

    Flight phases of jog and run lift both feet legitimately (up to ~10 cm), so the check
    is made on frames whose lowest foot moves slower than 0.5 m/s horizontally.
    """
    spec = humanoid()
    m = load_deepmimic(dm_path(shared_data, name))
    bp, br = m.body_states(spec)
    heights = m.foot_heights(spec)
    low = np.argmin(heights, axis=1)
    feet_xy = bp[:, spec.foot_indices, :2]
    speed = np.linalg.norm(np.diff(feet_xy, axis=0), axis=-1) * m.fps
    speed = np.concatenate([speed, speed[-1:]])[np.arange(m.num_frames), low]
    planted = speed < 0.5
    assert planted.sum() >= 4
    assert np.all(np.abs(heights.min(axis=1)[planted]) <= 0.03)
    # Lifting penetrating frames leaves no foot under the floor and changes nothing else.
    fixed = m.without_floor_penetration(spec)
    assert fixed.foot_heights(spec).min() >= -1e-9
    assert np.all(fixed.root_pos[:, 2] >= m.root_pos[:, 2] - 1e-12)


def test_deepmimic_save_load_round_trip(shared_data, tmp_path):
    m = load_deepmimic(dm_path(shared_data, "walk"))
    save_motion(m, tmp_path / "walk.npz")
    back = load_motion_npz(tmp_path / "walk.npz")
    for a in ("root_pos", "root_rot", "joint_rot"):
        np.testing.assert_allclose(getattr(back, a), getattr(m, a), atol=1e-6)
    assert (back.fps, back.loop, back.character_id) == (m.fps, m.loop, m.character_id)
    save_deepmimic(m, tmp_path / "walk.txt")
    again = load_deepmimic(tmp_path / "walk.txt")
    np.testing.assert_allclose(again.root_pos, m.root_pos, atol=1e-6)
    # q and -q are the same rotation: compare up to sign.
    dots = np.abs(np.sum(again.joint_rot * m.joint_rot, axis=-1))
    assert np.all(dots > 1 - 1e-6)


def test_mirroring_twice_is_identity_and_swaps_sides(shared_data):
    spec = humanoid()
    m = load_deepmimic(dm_path(shared_data, "walk"))
    mm = m.mirrored(spec)
    back = mm.mirrored(spec)
    np.testing.assert_allclose(back.root_pos, m.root_pos, atol=1e-12)
    np.testing.assert_allclose(back.joint_rot, m.joint_rot, atol=1e-12)
    bp, _ = m.body_states(spec)
    bpm, _ = mm.body_states(spec)
    r, l = spec.body_index("right_hand"), spec.body_index("left_hand")
    np.testing.assert_allclose(bpm[:, l] * [1, -1, 1], bp[:, r], atol=1e-9)


def test_resampling_keeps_the_clip(shared_data):
    m = load_deepmimic(dm_path(shared_data, "cartwheel"))  # 60 Hz
    r = m.resampled(30.0)
    assert r.fps == 30.0 and abs(r.duration - m.duration) < 1 / 30
    np.testing.assert_allclose(r.root_pos[:5], m.root_pos[::2][:5], atol=1e-4)  # source rate is 60.001 Hz
    p, q, j = m.sample(np.array([m.duration + 0.1]))  # wrap: one cycle on, shifted forward
    assert p[0, 0] != pytest.approx(m.root_pos[0, 0])


def _write(tmp_path, name, doc):
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return p


def _frame(n=44):
    f = [0.0333] + [0.0, 0.85, 0.0] + [1, 0, 0, 0] * 2 + [0.0] * (n - 12)
    for c in (12, 16, 21, 25, 30, 35, 39):
        if c + 4 <= n:
            f[c:c + 4] = [1, 0, 0, 0]
    return f[:n]


@pytest.mark.parametrize(
    "doc, needle",
    [
        ('{"Loop": "wrap", "Frames": [[0.03, 1, 2', "not valid JSON"),
        ({"Loop": "wrap"}, "'Frames'"),
        ({"Loop": "wrap", "Frames": []}, "no frames"),
        ({"Loop": "wrap", "Frames": [_frame(), _frame(43)]}, "frame 1"),
        ({"Loop": "sideways", "Frames": [_frame()]}, "'Loop'"),
        ({"Loop": "wrap", "Frames": [_frame(), [float("nan")] * 44]}, "frame 1"),
        ({"Loop": "wrap", "Frames": [_frame(), _frame()[:4] + ["x"] + _frame()[5:]]}, "frame 1"),
        ({"Loop": "wrap", "Frames": [_frame()[:4] + [0, 0, 0, 0] + _frame()[8:]]}, "zero length"),
    ],
)
def test_bad_deepmimic_files_raise_clear_errors(tmp_path, doc, needle):
    if isinstance(doc, dict) and doc.get("Frames") and any(
            isinstance(v, float) and np.isnan(v) for f in doc["Frames"] for v in f):
        text = json.dumps(doc).replace("NaN", "NaN")  # json allows NaN literals
        p = _write(tmp_path, "bad.txt", text)
    else:
        p = _write(tmp_path, "bad.txt", doc)
    with pytest.raises(DataError) as e:
        load_deepmimic(p)
    assert "bad.txt" in str(e.value) and needle in str(e.value)


def test_missing_and_unknown_files(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_any(tmp_path / "nope.txt")
    (tmp_path / "clip.xyz").write_text("x")
    with pytest.raises(DataError, match="unknown motion file type"):
        load_any(tmp_path / "clip.xyz")
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(DataError, match="bad.npz"):
        load_any(tmp_path / "bad.npz")


def test_npz_with_non_real_arrays_is_refused(shared_data, tmp_path):
    m = load_deepmimic(dm_path(shared_data, "walk"))
    save_motion(m, tmp_path / "ok.npz")
    with np.load(tmp_path / "ok.npz") as z:
        parts = {k: z[k] for k in z.files}
    parts["root_pos"] = parts["root_pos"].astype(complex)
    np.savez(tmp_path / "complex.npz", **parts)
    with pytest.raises(DataError, match="complex.npz.*root_pos.*real numbers"):
        load_motion_npz(tmp_path / "complex.npz")
