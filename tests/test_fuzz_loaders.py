"""Fuzzing the loaders of user files: every input loads or raises the project's own error.

Targets: DeepMimic motion JSON, dataset files (TOML and YAML, through ``load_library``),
retarget maps (TOML), recipes (JSON), trainer configs (TOML). Each target gets two kinds of
input from hypothesis, both derived from a valid file so that most cases get deep into the
loader: *structured* mutations of the parsed document (replace / delete / insert / duplicate a
node, with values of every JSON type, huge and non-finite numbers included) re-serialized, and
*textual* mutations of the file's text (tokens, lines, truncation, odd characters).

Contract checked per case: the loader returns, or raises an ``SMPError`` subclass; nothing
else escapes (no TypeError, KeyError, RecursionError, MemoryError, ...), one case takes well
under a second, and the peak RSS of the whole module stays bounded.

Counts of cases run per target are printed at the end of the module (``-s`` shows them) and
recorded in docs/reliability.md.
"""
from __future__ import annotations

import json
import math
import re
import resource
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.errors import SMPError

pytestmark = [pytest.mark.timeout(600), pytest.mark.usefixtures("address_space_cap")]

CASES: Counter = Counter()
CASE_SECONDS = 10.0  # one input must be dealt with in this time (a hang check; ~0.05 s typical, loaded CI boxes are slower)
RSS_GROWTH_LIMIT_MB = 400  # peak RSS growth over the whole module
FUZZ = settings(max_examples=300, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@pytest.fixture(scope="module", autouse=True)
def _bounded_memory_and_report():
    start = _rss_mb()
    yield
    grew = _rss_mb() - start
    print(f"\n[fuzz] cases per target: {dict(sorted(CASES.items()))}; total {sum(CASES.values())}; "
          f"peak RSS growth {grew:.0f} MB")
    assert grew < RSS_GROWTH_LIMIT_MB, f"peak RSS grew by {grew:.0f} MB while fuzzing"


def _expect_load_or_smp_error(target: str, fn, *args):
    """Run one case: the loader returns or raises SMPError, fast."""
    CASES[target] += 1
    t0 = time.perf_counter()
    try:
        out = fn(*args)
    except SMPError as e:
        assert str(e), "an SMPError without a message"
        out = None
    dt = time.perf_counter() - t0
    assert dt < CASE_SECONDS, f"{target}: one case took {dt:.2f} s"
    return out


# --------------------------------------------------------------------------------------
# generic mutations
# --------------------------------------------------------------------------------------
_ODD_NUMBERS = st.sampled_from([0, -1, 1, 2**63, -(2**63) - 1, 10**400, 1e308, -1e308, 5e-324,
                                float("nan"), float("inf"), float("-inf"), 0.5, -0.0, 1e-9, 1e9])
_LEAF = st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), _ODD_NUMBERS,
                  st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=10))


def _values(keys: list[str]):
    key = st.one_of(st.sampled_from(keys), st.text(max_size=6))
    return st.recursive(_LEAF, lambda c: st.one_of(st.lists(c, max_size=4),
                                                   st.dictionaries(key, c, max_size=4)), max_leaves=8)


def _nodes(doc, out=None):
    """Every (container, key) position in a JSON-like tree, pre-order."""
    out = [] if out is None else out
    if isinstance(doc, dict):
        for k in list(doc):
            out.append((doc, k))
            _nodes(doc[k], out)
    elif isinstance(doc, list):
        for i in range(len(doc)):
            out.append((doc, i))
            _nodes(doc[i], out)
    return out


def _struct_ops(keys: list[str]):
    v = _values(keys)
    k = st.one_of(st.sampled_from(keys), st.text(max_size=6))
    return st.lists(st.one_of(
        st.tuples(st.just("replace"), st.integers(0, 10**6), v),
        st.tuples(st.just("delete"), st.integers(0, 10**6)),
        st.tuples(st.just("insert"), st.integers(0, 10**6), k, v),
        st.tuples(st.just("dup"), st.integers(0, 10**6)),
        st.tuples(st.just("number"), st.integers(0, 10**6), _ODD_NUMBERS),
    ), min_size=1, max_size=4)


def _mutate_doc(doc, ops):
    doc = json.loads(json.dumps(doc))  # a deep copy
    for op in ops:
        nodes = _nodes(doc)
        if not nodes:
            return op[2] if op[0] == "replace" else doc
        parent, key = nodes[op[1] % len(nodes)]
        kind = op[0]
        if kind in ("replace", "number"):
            parent[key] = op[2]
        elif kind == "delete":
            del parent[key]
        elif kind == "insert":
            if isinstance(parent, dict):
                parent[op[2]] = op[3]
            else:
                parent.insert(key, op[3])
        elif kind == "dup":
            val = json.loads(json.dumps(parent[key]))
            if isinstance(parent, list):
                parent.insert(key, val)
            else:
                parent[f"{key}_"] = val
    return doc


_ATOMS = ["{", "}", "[", "]", ",", ":", "=", '"', "'", "\\", "\n", "\t", " ", "#", "null", "true",
          "false", "NaN", "Infinity", "-Infinity", "nan", "inf", "1e999", "-1", "0", "9" * 40,
          "\u00e9", "\u2028", "\x00", "\ufeff", "[[clips]]", "[ppo]", "[joints]", "- ", "&a", "*a",
          "!!python/object/apply:os.system ['true']", "<<: *a", "---", "~", "0x10", "1_000", "1979-05-27"]


def _text_ops():
    return st.lists(st.one_of(
        st.tuples(st.just("del_line"), st.integers(0, 10**6)),
        st.tuples(st.just("dup_line"), st.integers(0, 10**6)),
        st.tuples(st.just("del_token"), st.integers(0, 10**6)),
        st.tuples(st.just("replace_token"), st.integers(0, 10**6), st.sampled_from(_ATOMS)),
        st.tuples(st.just("insert"), st.integers(0, 10**6), st.sampled_from(_ATOMS)),
        st.tuples(st.just("insert_text"), st.integers(0, 10**6), st.text(max_size=6)),
        st.tuples(st.just("truncate"), st.integers(0, 10**6)),
    ), min_size=1, max_size=4)


def _mutate_text(text: str, ops) -> str:
    for op in ops:
        kind = op[0]
        if kind in ("del_line", "dup_line"):
            lines = text.split("\n")
            i = op[1] % len(lines)
            if kind == "del_line":
                del lines[i]
            else:
                lines.insert(i, lines[i])
            text = "\n".join(lines)
        elif kind in ("del_token", "replace_token"):
            toks = re.split(r"(\s+|[\[\]{},:=])", text)
            i = op[1] % len(toks)
            if kind == "del_token":
                del toks[i]
            else:
                toks[i] = op[2]
            text = "".join(toks)
        elif kind in ("insert", "insert_text"):
            i = op[1] % (len(text) + 1)
            text = text[:i] + op[2] + text[i:]
        else:
            text = text[: op[1] % (len(text) + 1)]
    return text


def _toml_value(v) -> str:
    """A tiny TOML writer (inline tables and arrays); invalid TOML for None, on purpose."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return "null"


def _toml(doc) -> str:
    if not isinstance(doc, dict):
        return f"value = {_toml_value(doc)}\n"
    return "".join(f"{json.dumps(str(k))} = {_toml_value(v)}\n" for k, v in doc.items())


def _write(path: Path, text: str) -> Path:
    path.write_bytes(text.encode("utf-8", "surrogatepass"))
    return path


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


# --------------------------------------------------------------------------------------
# DeepMimic motion JSON
# --------------------------------------------------------------------------------------
def _deepmimic_doc(frames: int = 12) -> dict:
    """A real-looking DeepMimic clip: a short walk-like swing written by save_deepmimic."""
    from core.character.humanoid import humanoid
    from core.geom import quat
    from core.motion.motion import Motion

    spec = humanoid()
    t = np.arange(frames) / 30.0
    J = spec.num_joints
    ang = 0.4 * np.sin(2 * np.pi * t)[:, None] * np.linspace(0.2, 1.0, J)[None, :]
    jrot = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), ang)
    rrot = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.1 * t)
    pos = np.stack([t, 0 * t, 0.9 + 0.02 * np.sin(4 * np.pi * t)], axis=-1)
    m = Motion(fps=30.0, root_pos=pos, root_rot=rrot, joint_rot=jrot, loop="wrap", name="walkish",
               character_id=spec.character_id)
    return m


@pytest.fixture(scope="module")
def deepmimic_valid(workdir):
    from core.motion.deepmimic import load_deepmimic, save_deepmimic

    p = workdir / "humanoid3d_valid.txt"
    save_deepmimic(_deepmimic_doc(), p)
    load_deepmimic(p)  # the seed file itself loads
    return json.loads(p.read_text())


DM_KEYS = ["Loop", "Frames", "wrap", "none"]


@FUZZ
@given(ops=_struct_ops(DM_KEYS))
def test_fuzz_deepmimic_structured(workdir, deepmimic_valid, ops):
    from core.motion.deepmimic import load_deepmimic

    doc = _mutate_doc(deepmimic_valid, ops)
    m = _expect_load_or_smp_error("deepmimic", load_deepmimic, _write(workdir / "dm_s.txt", json.dumps(doc)))
    if m is not None:
        assert m.num_frames >= 1 and np.isfinite(m.joint_rot).all() and m.fps > 0


@FUZZ
@given(ops=_text_ops())
def test_fuzz_deepmimic_text(workdir, deepmimic_valid, ops):
    from core.motion.deepmimic import load_deepmimic

    text = _mutate_text(json.dumps(deepmimic_valid, indent=0), ops)
    _expect_load_or_smp_error("deepmimic", load_deepmimic, _write(workdir / "dm_t.txt", text))


@settings(FUZZ, max_examples=120)
@given(durations=st.lists(st.one_of(st.floats(-1e6, 1e12), _ODD_NUMBERS), min_size=2, max_size=12))
def test_fuzz_deepmimic_frame_durations(workdir, deepmimic_valid, durations):
    """Uneven frame times are resampled onto a grid: a huge or tiny duration must not blow memory up."""
    from core.motion.deepmimic import load_deepmimic

    doc = json.loads(json.dumps(deepmimic_valid))
    for fr, d in zip(doc["Frames"], durations):
        fr[0] = d
    _expect_load_or_smp_error("deepmimic", load_deepmimic, _write(workdir / "dm_d.txt", json.dumps(doc)))


# --------------------------------------------------------------------------------------
# dataset files (TOML and YAML), through load_library with a real clip beside them
# --------------------------------------------------------------------------------------
DS_KEYS = ["name", "description", "clips", "fps", "file", "weight", "style", "content", "mirror", "map",
           "start", "end", "clip.txt", "missing.txt", "data:x.txt", "embedded:x.txt", "cmu", "/etc/passwd"]


@pytest.fixture(scope="module")
def dataset_valid(workdir, deepmimic_valid):
    (workdir / "clip.txt").write_text(json.dumps(deepmimic_valid))
    return {"name": "fuzzset", "description": "two clips",
            "clips": [{"file": "clip.txt", "weight": 2.0, "style": "happy", "content": "walk", "mirror": True,
                       "start": 1, "end": 10},
                      {"file": "clip.txt", "weight": 1, "style": "sad"}]}


def _load_dataset(path):
    from core.motion.library import load_library

    lib = load_library(path)
    assert lib.clips and np.isfinite(lib.weights).all() and abs(lib.weights.sum() - 1) < 1e-6
    for c in lib.clips:
        assert c.motion.num_frames >= 1
    return lib


@FUZZ
@given(ops=_struct_ops(DS_KEYS), as_yaml=st.booleans())
def test_fuzz_dataset_structured(workdir, dataset_valid, ops, as_yaml):
    doc = _mutate_doc(dataset_valid, ops)
    if as_yaml:
        path = _write(workdir / "ds_s.yaml", yaml.safe_dump(doc, allow_unicode=True))
    else:
        path = _write(workdir / "ds_s.toml", _toml(doc))
    _expect_load_or_smp_error("dataset", _load_dataset, path)


@FUZZ
@given(ops=_text_ops(), as_yaml=st.booleans())
def test_fuzz_dataset_text(workdir, dataset_valid, ops, as_yaml):
    if as_yaml:
        path = _write(workdir / "ds_t.yml", _mutate_text(yaml.safe_dump(dataset_valid), ops))
    else:
        toml = ('name = "fuzzset"\ndescription = "two clips"\n\n[[clips]]\nfile = "clip.txt"\nweight = 2.0\n'
                'style = "happy"\ncontent = "walk"\nmirror = true\nstart = 1\nend = 10\n\n'
                '[[clips]]\nfile = "clip.txt"\nweight = 1\nstyle = "sad"\n')
        path = _write(workdir / "ds_t.toml", _mutate_text(toml, ops))
    _expect_load_or_smp_error("dataset", _load_dataset, path)


def test_yaml_dataset_cannot_construct_python_objects(workdir):
    marker = workdir / "yaml_pwned"
    p = _write(workdir / "evil.yaml", f"clips: !!python/object/apply:os.system ['touch {marker}']\n")
    _expect_load_or_smp_error("dataset", _load_dataset, p)
    assert not marker.exists()


# --------------------------------------------------------------------------------------
# retarget maps (TOML)
# --------------------------------------------------------------------------------------
RT_KEYS = ["name", "up_axis", "detect", "joints", "y", "z", "Hips", "left_hip", "right_wrist", "spine"]


@pytest.fixture(scope="module")
def retarget_valid():
    import tomllib

    from core.motion.retarget import MAP_DIR

    return tomllib.loads((MAP_DIR / "cmu.toml").read_text())


def _load_map(path):
    from core.motion.retarget import LANDMARKS, RetargetMap

    m = RetargetMap.load(path)
    assert set(m.joints) == set(LANDMARKS) and all(isinstance(v, str) for v in m.joints.values())
    assert all(isinstance(d, str) for d in m.detect) and m.up_axis in ("y", "z")
    return m


@FUZZ
@given(ops=_struct_ops(RT_KEYS))
def test_fuzz_retarget_map_structured(workdir, retarget_valid, ops):
    doc = _mutate_doc(retarget_valid, ops)
    _expect_load_or_smp_error("retarget_map", _load_map, _write(workdir / "map_s.toml", _toml(doc)))


@FUZZ
@given(ops=_text_ops())
def test_fuzz_retarget_map_text(workdir, ops):
    from core.motion.retarget import MAP_DIR

    text = _mutate_text((MAP_DIR / "cmu.toml").read_text(), ops)
    _expect_load_or_smp_error("retarget_map", _load_map, _write(workdir / "map_t.toml", text))


# --------------------------------------------------------------------------------------
# recipes (JSON)
# --------------------------------------------------------------------------------------
RC_KEYS = ["format", "version", "name", "prior", "root", "character_id", "kind", "uncond", "style", "masked",
           "cfg_weight", "parts", "rest", "groups", "recipe", "upper", "lower", "smp-recipe"]

RECIPE_VALID = {"format": "smp-recipe", "version": 1, "name": "mix", "prior": "runs/priors/p",
                "character_id": "humanoid",
                "root": {"kind": "masked",
                         "parts": [{"groups": ["upper"], "recipe": {"kind": "style", "style": "happy", "cfg_weight": 2.0}},
                                   {"groups": ["lower"], "recipe": {"kind": "uncond"}}],
                         "rest": {"kind": "style", "style": "sad"}}}


def _load_recipe(path):
    from core.prior.recipe import Recipe, recipe_styles

    r = Recipe.load(path)
    r.content_hash()
    assert Recipe.from_dict(json.loads(r.to_json())) == r  # what loads also round-trips
    recipe_styles(r.root)
    return r


@FUZZ
@given(ops=_struct_ops(RC_KEYS))
def test_fuzz_recipe_structured(workdir, ops):
    doc = _mutate_doc(RECIPE_VALID, ops)
    _expect_load_or_smp_error("recipe", _load_recipe, _write(workdir / "r_s.json", json.dumps(doc)))


@FUZZ
@given(ops=_text_ops())
def test_fuzz_recipe_text(workdir, ops):
    text = _mutate_text(json.dumps(RECIPE_VALID, indent=1), ops)
    _expect_load_or_smp_error("recipe", _load_recipe, _write(workdir / "r_t.json", text))


def test_recipe_deep_nesting_is_refused(workdir):
    deep = '{"kind": "masked", "parts": [{"groups": ["upper"], "recipe": ' * 50 + '{"kind": "uncond"}' + "}]}" * 50
    doc = '{"format": "smp-recipe", "version": 1, "prior": "p", "root": ' + deep + "}"
    _expect_load_or_smp_error("recipe", _load_recipe, _write(workdir / "deep.json", doc))
    _expect_load_or_smp_error("recipe", _load_recipe, _write(workdir / "deeper.json", "[" * 100_000 + "]" * 100_000))


# --------------------------------------------------------------------------------------
# trainer configs (TOML)
# --------------------------------------------------------------------------------------
CFG_VALID = ('name = "fuzz"\nout = "runs/train/fuzz"\ntask = "target_speed"\nreward = "none"\n'
             'num_envs = 8\nrollout_steps = 16\niterations = 10\nseed = 3\nthreads = 1\ncfg_weight = 1.5\n'
             'prior_weight = 0.5\ntask_weight = 0.5\ndiffusion_steps = [22, 15, 8]\nepisode_seconds = 10.0\n'
             'state_init = "default"\ncheckpoint_every = 5\ntask_config = {speed_range = [1.0, 2.0]}\n\n'
             '[ppo]\nactor_hidden = [64, 32]\ncritic_hidden = [64]\naction_std = 0.05\noptimizer = "adam"\n'
             'actor_lr = 3e-4\ncritic_lr = 3e-4\ngamma = 0.99\nlam = 0.95\nclip = 0.2\nactor_epochs = 5\n')


def _cfg_keys():
    from dataclasses import fields

    from core.rl.config import TrainerConfig
    from core.rl.ppo import PPOConfig

    return [f.name for f in fields(TrainerConfig)] + [f.name for f in fields(PPOConfig)] + ["ppo", "smp", "amp"]


def _load_cfg(path):
    from core.rl.config import TrainerConfig, load_trainer_config

    cfg = load_trainer_config(path)
    d = cfg.to_dict()
    json.dumps(d, allow_nan=True)  # what a run writes into spec.json
    TrainerConfig.from_dict(d)  # and what a resume reads back
    return cfg


@FUZZ
@given(ops=_struct_ops(_cfg_keys()))
def test_fuzz_trainer_config_structured(workdir, ops):
    import tomllib

    doc = _mutate_doc(tomllib.loads(CFG_VALID), ops)
    _expect_load_or_smp_error("trainer_config", _load_cfg, _write(workdir / "c_s.toml", _toml(doc)))


@FUZZ
@given(ops=_text_ops())
def test_fuzz_trainer_config_text(workdir, ops):
    _expect_load_or_smp_error("trainer_config", _load_cfg, _write(workdir / "c_t.toml", _mutate_text(CFG_VALID, ops)))


def test_seed_files_load(workdir, deepmimic_valid, dataset_valid, retarget_valid):
    """The unmutated seeds load, so the fuzzers start from inputs that reach deep into the loaders."""
    import tomllib

    from core.prior.recipe import Recipe

    assert _load_dataset(_write(workdir / "seed.toml", _toml(dataset_valid))).clips
    assert _load_dataset(_write(workdir / "seed.yaml", yaml.safe_dump(dataset_valid))).clips
    assert _load_map(_write(workdir / "seed_map.toml", _toml(retarget_valid))).name == "cmu"
    assert isinstance(_load_recipe(_write(workdir / "seed.json", json.dumps(RECIPE_VALID))), Recipe)
    assert _load_cfg(_write(workdir / "seed_cfg.toml", CFG_VALID)).ppo.actor_hidden == (64, 32)
    assert _load_cfg(_write(workdir / "seed_cfg2.toml", _toml(tomllib.loads(CFG_VALID)))).num_envs == 8


@pytest.mark.parametrize("target", ["deepmimic", "dataset_toml", "dataset_yaml", "retarget_map", "recipe",
                                    "trainer_config"])
def test_deeply_nested_input_is_refused(workdir, target):
    """100 000 nested brackets: the parsers recurse, and a RecursionError must not escape."""
    from core.motion.deepmimic import load_deepmimic

    n = 100_000
    nest = "[" * n + "]" * n
    cases = {"deepmimic": (load_deepmimic, "deep.txt", '{"Loop": "none", "Frames": ' + nest + "}"),
             "dataset_toml": (_load_dataset, "deep.toml", "clips = " + nest + "\n"),
             "dataset_yaml": (_load_dataset, "deep.yaml", "clips: " + nest + "\n"),
             "retarget_map": (_load_map, "deep_map.toml", "detect = " + nest + "\n"),
             "recipe": (_load_recipe, "deep2.json", nest),
             "trainer_config": (_load_cfg, "deep_cfg.toml", "diffusion_steps = " + nest + "\n")}
    fn, name, text = cases[target]
    _expect_load_or_smp_error(target.split("_")[0] if target.startswith("dataset") else target, fn,
                              _write(workdir / name, text))


@pytest.mark.parametrize("weight", ["1e308", "1.7e308", str(10**400), "5e-324", "nan", "inf", "0", "-1", "true",
                                    '"2"', "[1]"])
def test_odd_clip_weights(workdir, dataset_valid, weight):
    """Weights either load (and normalize to finite probabilities) or are refused, never overflow."""
    text = ('[[clips]]\nfile = "clip.txt"\nweight = ' + weight + '\n[[clips]]\nfile = "clip.txt"\n'
            'weight = ' + weight + '\n[[clips]]\nfile = "clip.txt"\n')
    _expect_load_or_smp_error("dataset", _load_dataset, _write(workdir / "w.toml", text))


def test_numbers_too_large_for_a_float_are_refused():
    """10**400 is a valid TOML/JSON integer but no float: a clear error, never OverflowError."""
    from core.errors import SMPError
    from core.prior.recipe import Recipe
    from core.rl.config import TrainerConfig

    with pytest.raises(SMPError, match="prior_weight"):
        TrainerConfig.from_dict({"prior_weight": 10 ** 400})
    with pytest.raises(SMPError, match="actor_lr"):
        TrainerConfig.from_dict({"ppo": {"actor_lr": 10 ** 400}})
    with pytest.raises(SMPError, match="cfg_weight"):
        Recipe.from_dict({"format": "smp-recipe", "version": 1, "prior": "x",
                          "root": {"kind": "style", "style": "a", "cfg_weight": 10 ** 400}})
