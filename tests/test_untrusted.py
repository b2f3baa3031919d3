"""Untrusted files: loading a checkpoint, recipe, motion, queue or config never runs code from it.

A pickle whose unpickling creates a marker file (``_Evil``) is disguised as every kind of
file the project opens: prior, policy and AMP discriminator checkpoints, recipes, motion
``.npz`` files, the queue JSON, trainer configs and dataset files; also a ``torch.save``
archive holding it (the format a careless ``torch.load`` would unpickle) and an ``.npz``
whose array is an object array (numpy pickles those). Each is refused with the project's
error type and the marker never appears. Then the checkpoint loaders are fuzzed: mutated
headers and bytes of valid checkpoints load or raise ``SMPError``, nothing else.
"""
from __future__ import annotations

import io
import json
import pickle
import struct
import time
import zipfile
from collections import Counter

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from core.errors import SMPError

pytestmark = [pytest.mark.timeout(120), pytest.mark.usefixtures("address_space_cap")]
CASES: Counter = Counter()


class _Evil:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _payloads(marker):
    """(label, bytes) of every disguise: raw pickle (protocols 0, 2, 5), torch.save zip, object-array npz."""
    out = [(f"pickle{p}", pickle.dumps(_Evil(str(marker)), protocol=p)) for p in (0, 2, 5)]
    buf = io.BytesIO()
    torch.save({"state_dict": _Evil(str(marker))}, buf)
    out.append(("torch_save", buf.getvalue()))
    buf = io.BytesIO()
    np.savez(buf, header=np.array([_Evil(str(marker))], dtype=object), root_pos=np.zeros((2, 3)),
             root_rot=np.zeros((2, 4)), joint_rot=np.zeros((2, 14, 4)))
    out.append(("npz_object_array", buf.getvalue()))
    # A safetensors-looking header followed by a pickle.
    meta = json.dumps({"__metadata__": {"format": "smp-policy"}}).encode()
    out.append(("st_header_then_pickle", struct.pack("<Q", len(meta)) + meta + pickle.dumps(_Evil(str(marker)))))
    return out


def test_the_payload_really_runs_when_unpickled(tmp_path):
    marker = tmp_path / "pwned"
    for label, blob in _payloads(marker):
        if label.startswith("pickle"):
            pickle.loads(blob)
            assert marker.exists(), label
            marker.unlink()
    torch.load(io.BytesIO(dict(_payloads(marker))["torch_save"]), weights_only=False)
    assert marker.exists()


# --- the loaders ----------------------------------------------------------------------------
def _demo_windows():
    return np.random.default_rng(0).normal(size=(8, 10, 114)).astype(np.float32)


def _load_prior(p):
    from core.diffusion.checkpoint import load_prior

    return load_prior(p)


def _load_policy(p):
    from core.rl.checkpoint import load_policy

    return load_policy(p)


def _load_policy_ckpt(p):
    from core.rl.checkpoint import load_checkpoint

    return load_checkpoint(p)


def _load_amp(p):
    from core.character.humanoid import humanoid
    from core.motion.features import feature_layout
    from core.prior.amp import AMPReward

    AMPReward.from_file(p, feature_layout(humanoid()))


def _load_recipe(p):
    from core.prior.recipe import Recipe

    return Recipe.load(p)


def _load_motion(p):
    from core.motion.storage import load_motion_npz

    return load_motion_npz(p)


def _load_any_motion(p):
    from core.motion.loaders import load_any

    return load_any(p)


def _load_queue(p):
    from core.jobs.queue import JobQueue

    return JobQueue(p)


def _load_cfg(p):
    from core.rl.config import load_trainer_config

    return load_trainer_config(p)


def _load_dataset(p):
    from core.motion.library import load_library

    return load_library(p)


LOADERS = {
    "prior": (_load_prior, "prior.safetensors"),
    "prior_folder_file": (_load_prior, "run/prior.safetensors"),
    "policy": (_load_policy, "iter_000001.safetensors"),
    "policy_checkpoint": (_load_policy_ckpt, "best.safetensors"),
    "amp_discriminator": (_load_amp, "disc.safetensors"),
    "recipe": (_load_recipe, "recipe.json"),
    "motion_npz": (_load_motion, "clip.npz"),
    "motion_any_npz": (_load_any_motion, "clip2.npz"),
    "motion_any_deepmimic": (_load_any_motion, "humanoid3d_x.txt"),
    "queue": (_load_queue, "queue.json"),
    "trainer_config": (_load_cfg, "exp.toml"),
    "dataset": (_load_dataset, "set.toml"),
}


@pytest.mark.parametrize("kind", sorted(LOADERS))
def test_malicious_pickle_disguised_as_each_file_type_is_refused(tmp_path, kind):
    fn, name = LOADERS[kind]
    marker = tmp_path / "pwned"
    for label, blob in _payloads(marker):
        f = tmp_path / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(blob)
        with pytest.raises(SMPError) as ei:
            fn(f)
        assert f.name in str(ei.value) or str(f.parent) in str(ei.value), (kind, label, str(ei.value))
        assert not marker.exists(), f"{kind}: the {label} payload ran"
        CASES["disguised_pickles"] += 1


def test_npz_with_an_object_array_is_refused_even_beside_valid_arrays(tmp_path):
    from core.character.humanoid import humanoid
    from core.motion.motion import Motion
    from core.motion.storage import load_motion_npz, save_motion

    spec = humanoid()
    T, J = 3, spec.num_joints
    q = np.zeros((T, J, 4))
    q[..., 0] = 1
    m = Motion(fps=30.0, root_pos=np.zeros((T, 3)), root_rot=q[:, 0], joint_rot=q, loop="clamp", name="ok",
               character_id=spec.character_id)
    good = save_motion(m, tmp_path / "good.npz")
    assert load_motion_npz(good).num_frames == T
    marker = tmp_path / "pwned"
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    for victim in ("header", "root_pos", "joint_rot"):
        bad = dict(arrays)
        bad[victim] = np.array([_Evil(str(marker))], dtype=object)
        buf = io.BytesIO()
        np.savez(buf, **bad)
        f = tmp_path / f"bad_{victim}.npz"
        f.write_bytes(buf.getvalue())
        with pytest.raises(SMPError, match=f.name):
            load_motion_npz(f)
        assert not marker.exists()
        CASES["object_arrays"] += 1


def test_planted_pickle_checkpoint_stops_a_resume_without_running(tmp_path):
    """A run folder whose latest checkpoint is a pickle: train() refuses it, the payload never runs."""
    from core.jobs.run_dir import RunDir
    from core.rl.config import TrainerConfig
    from core.rl.trainer import train

    marker = tmp_path / "pwned"
    run = RunDir(tmp_path / "run")
    run.create()
    buf = io.BytesIO()
    torch.save({"net": _Evil(str(marker))}, buf)
    run.checkpoint_path(5).write_bytes(buf.getvalue())
    cfg = TrainerConfig(out=str(run.path), task="target_speed", reward="none", num_envs=2, rollout_steps=4,
                        iterations=6, threads=1, ppo={"actor_hidden": [8], "critic_hidden": [8]})
    with pytest.raises(SMPError, match="iter_000005"):
        train(cfg)
    assert not marker.exists()
    CASES["disguised_pickles"] += 1


# --- fuzzing the checkpoint loaders with mutated valid files ----------------------------------
@pytest.fixture(scope="module")
def valid_checkpoints(tmp_path_factory):
    """A tiny valid prior, policy and AMP discriminator checkpoint (bytes)."""
    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import save_prior
    from core.diffusion.denoiser import Denoiser, DenoiserConfig
    from core.diffusion.schedule import NoiseSchedule
    from core.motion.features import FeatureNormalizer, feature_layout
    from core.prior.amp import AMPReward
    from core.rl.checkpoint import load_policy, save_checkpoint
    from core.rl.config import TrainerConfig
    from core.rl.ppo import PPO

    d = tmp_path_factory.mktemp("ckpt")
    torch.manual_seed(0)
    net = Denoiser(DenoiserConfig(width=16, layers=1, heads=2, mlp_ratio=2, time_channels=16)).eval()
    save_prior(d / "prior.safetensors", model=net, ema=net, normalizer=FeatureNormalizer(np.zeros(114), np.ones(114)),
               layout=feature_layout(humanoid()), schedule=NoiseSchedule(50), styles=[], data_summary={}, step=0)
    _load_prior(d / "prior.safetensors")
    cfg = TrainerConfig(reward="none", num_envs=2, ppo={"actor_hidden": [8], "critic_hidden": [8]})
    ppo = PPO(5, 3, cfg.ppo)
    header = {"iteration": 1, "samples": 8, "config": cfg.to_dict(), "obs_size": 5, "act_size": 3,
              "reward_state": {}, "best_score": None}
    save_checkpoint(d / "policy.safetensors", ppo.state(), header, torch.Generator().get_state())
    load_policy(d / "policy.safetensors")
    from core.prior.amp import AMPConfig

    amp = AMPReward(feature_layout(humanoid()), AMPConfig(hidden=[8], replay_size=16), demo_windows=_demo_windows())
    amp.save(d / "disc.safetensors")
    _load_amp(d / "disc.safetensors")
    return {k: (d / f"{k}.safetensors").read_bytes() for k in ("prior", "policy", "disc")}


def _split(raw: bytes):
    n = int.from_bytes(raw[:8], "little")
    return json.loads(raw[8:8 + n]), raw[8 + n:]


def _join(head: dict, body: bytes) -> bytes:
    h = json.dumps(head).encode()
    h += b" " * (-len(h) % 8)
    return struct.pack("<Q", len(h)) + h + body


_VALUE = st.one_of(st.none(), st.booleans(), st.integers(-(2**64), 2**64), st.floats(allow_nan=True),
                   st.text(max_size=8), st.lists(st.integers(-3, 3), max_size=3),
                   st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))
_HEADER_KEYS = ["format", "format_version", "header", "iteration", "config", "obs_size", "act_size", "ppo",
                "actor_opt_groups", "critic_opt_groups", "denoiser", "schedule", "layout", "styles", "step",
                "frames", "channels", "window", "actor_hidden", "width", "layers", "heads", "N", "character_id",
                "hidden", "reward_scale", "describe", "blocks", "fps"]


def _mutate_meta(meta: dict, ops) -> dict:
    """Mutate the string metadata and, inside it, the JSON ``header`` (if any)."""
    meta = dict(meta)
    hkey = "header" if "header" in meta else "describe"  # the AMP discriminator's JSON entry is "describe"
    header = json.loads(meta[hkey]) if hkey in meta else None
    for kind, key, value in ops:
        if kind == "meta":
            if value is None:
                meta.pop(key, None)
            else:
                meta[key] = json.dumps(value) if not isinstance(value, str) else value
        elif header is not None:
            if kind == "header_del":
                header.pop(key, None)
                if isinstance(header.get("config"), dict):
                    header["config"].pop(key, None)
                    if isinstance(header["config"].get("ppo"), dict):
                        header["config"]["ppo"].pop(key, None)
            else:
                for t in (header, header.get("denoiser"), header.get("config"), header.get("layout")):
                    if isinstance(t, dict) and key in t:
                        t[key] = value
                        break
                else:
                    header[key] = value
    if header is not None and hkey in meta:
        meta[hkey] = json.dumps(header)
    return meta


_META_OPS = st.lists(st.tuples(st.sampled_from(["meta", "header_set", "header_set", "header_del"]),
                               st.sampled_from(_HEADER_KEYS), _VALUE), min_size=1, max_size=3)
CKPT_FUZZ = settings(max_examples=200, deadline=None, derandomize=True, database=None,
                     suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
CKPT_LOADERS = {"prior": _load_prior, "policy": _load_policy, "disc": _load_amp}


def _case(kind: str, fn, path):
    CASES[f"checkpoint_{kind}"] += 1
    t0 = time.perf_counter()
    try:
        fn(path)
    except SMPError:
        pass
    assert time.perf_counter() - t0 < 2.0


@pytest.mark.parametrize("kind", sorted(CKPT_LOADERS))
@CKPT_FUZZ
@given(ops=_META_OPS)
def test_fuzz_checkpoint_headers(tmp_path_factory, valid_checkpoints, kind, ops):
    head, body = _split(valid_checkpoints[kind])
    head["__metadata__"] = _mutate_meta(head.get("__metadata__", {}), ops)
    p = tmp_path_factory.getbasetemp() / f"fuzz_{kind}.safetensors"
    p.write_bytes(_join(head, body))
    _case(kind, CKPT_LOADERS[kind], p)


_BYTE_OPS = st.lists(st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 10**9), st.integers(0, 255)),
    st.tuples(st.just("truncate"), st.integers(0, 10**9), st.just(0)),
    st.tuples(st.just("tensor"), st.integers(0, 10**9), st.sampled_from(["shape", "dtype", "offsets", "drop"])),
), min_size=1, max_size=3)


@pytest.mark.parametrize("kind", sorted(CKPT_LOADERS))
@CKPT_FUZZ
@given(ops=_BYTE_OPS)
@example(ops=[("truncate", 0, 0), ("flip", 0, 0)])  # an empty file, then a flip: a harness bug once
def test_fuzz_checkpoint_bytes(tmp_path_factory, valid_checkpoints, kind, ops):
    raw = valid_checkpoints[kind]
    for op, i, v in ops:
        if op == "flip":
            if not raw:  # truncated to nothing already: there is no byte to change
                continue
            raw = raw[: i % len(raw)] + bytes([v]) + raw[i % len(raw) + 1:]
        elif op == "truncate":
            raw = raw[: i % (len(raw) + 1)]
        else:
            try:
                head, body = _split(raw)
            except Exception:
                continue
            names = sorted(k for k in head if k != "__metadata__")
            if not names:
                continue
            name = names[i % len(names)]
            if v == "shape":
                head[name]["shape"] = [s + 1 for s in head[name]["shape"]] or [1]
            elif v == "dtype":
                head[name]["dtype"] = ["F16", "I64", "BOOL", "U8", "F64"][i % 5]
            elif v == "offsets":
                head[name]["data_offsets"] = [0, 2**40]
            else:
                del head[name]
            raw = _join(head, body)
    p = tmp_path_factory.getbasetemp() / f"fuzzb_{kind}.safetensors"
    p.write_bytes(raw)
    _case(kind, CKPT_LOADERS[kind], p)


def test_zip_bomb_like_npz_is_refused_fast(tmp_path):
    """An .npz claiming a huge array (header of a 10^12-element array) is refused, not allocated."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        hdr = "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000, 1000000), }"
        hdr = hdr + " " * (-(len(hdr) + 11) % 64) + "\n"
        npy = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(hdr)) + hdr.encode() + b"\0" * 64
        for k in ("header", "root_pos", "root_rot", "joint_rot"):
            z.writestr(f"{k}.npy", npy)
    f = tmp_path / "bomb.npz"
    f.write_bytes(buf.getvalue())
    t0 = time.perf_counter()
    with pytest.raises(SMPError, match="bomb.npz"):
        _load_motion(f)
    assert time.perf_counter() - t0 < 2.0


_ARRAY = st.one_of(
    st.sampled_from(["f8", "f4", "i8", "u1", "U3", "c16", "?", "V4", [("a", "f8")]]).flatmap(
        lambda dt: st.lists(st.integers(0, 16), min_size=0, max_size=3).map(
            lambda shape: np.zeros(shape, dtype=dt))),
    st.just(np.full((3, 3), np.nan)), st.just(np.array(b"{}")),
)
_NPZ_OPS = st.lists(st.one_of(
    st.tuples(st.just("array"), st.sampled_from(["header", "root_pos", "root_rot", "joint_rot", "extra"]), _ARRAY),
    st.tuples(st.just("drop"), st.sampled_from(["header", "root_pos", "root_rot", "joint_rot"]), st.none()),
    st.tuples(st.just("header"), st.sampled_from(["format", "version", "fps", "loop", "name", "character_id",
                                                  "meta"]), _VALUE),
    st.tuples(st.just("header_text"), st.just("header"), st.text(max_size=12)),
), min_size=1, max_size=3)


@settings(CKPT_FUZZ, max_examples=200)
@given(ops=_NPZ_OPS)
def test_fuzz_motion_npz(tmp_path_factory, ops):
    from core.character.humanoid import humanoid

    spec = humanoid()
    T, J = 4, spec.num_joints
    q = np.zeros((T, J, 4))
    q[..., 0] = 1
    header = {"format": "smp-motion", "version": 1, "fps": 30.0, "loop": "clamp", "name": "x",
              "character_id": spec.character_id, "meta": {}}
    arrays = {"root_pos": np.zeros((T, 3)), "root_rot": q[:, 0].copy(), "joint_rot": q}
    text = None
    for kind, key, value in ops:
        if kind == "array":
            arrays[key] = value
        elif kind == "drop":
            arrays.pop(key, None)
            header.pop(key, None)
        elif kind == "header":
            header[key] = value
        else:
            text = value
    if "header" not in arrays or not isinstance(arrays.get("header"), np.ndarray) or key != "header":
        raw = (text if text is not None else json.dumps(header)).encode("utf-8", "surrogatepass")
        arrays.setdefault("header", np.frombuffer(raw, dtype=np.uint8))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    p = tmp_path_factory.getbasetemp() / "fuzz_motion.npz"
    p.write_bytes(buf.getvalue())
    CASES["motion_npz"] += 1
    t0 = time.perf_counter()
    try:
        m = _load_motion(p)
    except SMPError:
        pass
    else:
        assert np.isfinite(m.joint_rot).all() and m.num_frames >= 1
    assert time.perf_counter() - t0 < 2.0


def test_report_counts():
    print(f"\n[untrusted] cases: {dict(sorted(CASES.items()))}")


def test_no_product_code_unpickles():
    """The guide promises nothing is ever unpickled: no module of the product imports pickle or
    loads with torch.load (whose default once unpickled) or numpy with allow_pickle=True."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    bad = re.compile(r"^\s*(import pickle|from pickle|import cPickle)|torch\.load\(|allow_pickle\s*=\s*True", re.M)
    hits = [f"{p.relative_to(root)}: {m.group(0).strip()}"
            for d in ("core", "app", "viewers") for p in sorted((root / d).rglob("*.py"))
            for m in bad.finditer(p.read_text())]
    assert not hits, hits
