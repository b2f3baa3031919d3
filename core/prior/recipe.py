"""Recipes: small JSON descriptions of a composed prior, compiled to one ε-function.

A recipe names a base prior checkpoint and a tree of parts:

    {"kind": "uncond"}
    {"kind": "style", "style": "happy", "cfg_weight": 1.0}
    {"kind": "masked", "parts": [{"groups": ["upper"], "recipe": {...}},
                                 {"groups": ["lower"], "recipe": {...}}],
                       "rest": {"kind": "uncond"}}

Masked parts take the channels of their body groups (``FeatureLayout.group_mask``); the
optional ``rest`` fills any channel no part claims. The compiled ε-function is what both
the SMP reward and the samplers (previews, GSI) call, so a preview shows exactly what a
policy is rewarded for.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from core.errors import ConfigError, DataError
from core.files import atomic_write_text, read_json
from core.values import is_finite_number

FORMAT = "smp-recipe"
VERSION = 1
CFG_RANGE = (0.0, 10.0)
EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class Recipe:
    prior: str  # path of the prior checkpoint
    root: dict  # the part tree
    name: str = ""
    character_id: str | None = None

    def to_dict(self) -> dict:
        d = {"format": FORMAT, "version": VERSION, "name": self.name, "prior": self.prior, "root": self.root}
        if self.character_id:
            d["character_id"] = self.character_id
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    def content_hash(self) -> str:
        """Hash of what the recipe computes (not its name), for run provenance."""
        body = json.dumps({"prior": self.prior, "root": self.root}, sort_keys=True)
        return hashlib.sha256(body.encode()).hexdigest()[:16]

    def save(self, path: str | Path) -> None:
        atomic_write_text(path, self.to_json())

    @classmethod
    def from_dict(cls, d: Any, source: str = "<recipe>") -> "Recipe":
        if not isinstance(d, dict):
            raise DataError(source, "a recipe must be a JSON object")
        if d.get("format") != FORMAT:
            raise DataError(source, f"field 'format' must be {FORMAT!r}", where="field 'format'")
        if d.get("version") != VERSION:
            raise DataError(source, f"unsupported version {d.get('version')!r}; this build reads {VERSION}",
                            where="field 'version'")
        unknown = set(d) - {"format", "version", "name", "prior", "root", "character_id"}
        if unknown:
            raise DataError(source, f"unknown field(s) {sorted(unknown)}")
        if not isinstance(d.get("prior"), str) or not d["prior"]:
            raise DataError(source, "field 'prior' must name a prior checkpoint path", where="field 'prior'")
        if d.get("character_id") is not None and not isinstance(d["character_id"], str):
            raise DataError(source, "field 'character_id' must be a string", where="field 'character_id'")
        if not isinstance(d.get("name", ""), str):
            raise DataError(source, "field 'name' must be a string", where="field 'name'")
        _check_part(d.get("root"), source, "root")
        return cls(prior=d["prior"], root=d["root"], name=str(d.get("name", "")),
                   character_id=d.get("character_id"))

    @classmethod
    def load(cls, path: str | Path) -> "Recipe":
        doc = read_json(path, "recipe file")
        return cls.from_dict(doc, str(path))


def uncond() -> dict:
    return {"kind": "uncond"}


def style(name: str, cfg_weight: float = 1.0) -> dict:
    return {"kind": "style", "style": name, "cfg_weight": cfg_weight}


def masked(parts: list[tuple[list[str], dict]], rest: dict | None = None) -> dict:
    d: dict = {"kind": "masked", "parts": [{"groups": list(g), "recipe": r} for g, r in parts]}
    if rest is not None:
        d["rest"] = rest
    return d


def _check_part(p: Any, source: str, where: str, depth: int = 0) -> None:
    if depth > 8:
        raise DataError(source, "recipe nesting is deeper than 8 levels", where=where)
    if not isinstance(p, dict) or p.get("kind") not in ("uncond", "style", "masked"):
        raise DataError(source, "each part needs 'kind': \"uncond\", \"style\" or \"masked\"", where=where)
    kind = p["kind"]
    allowed = {"uncond": {"kind"}, "style": {"kind", "style", "cfg_weight"},
               "masked": {"kind", "parts", "rest"}}[kind]
    extra = set(p) - allowed
    if extra:
        raise DataError(source, f"unknown field(s) {sorted(extra)} for a {kind!r} part", where=where)
    if kind == "style":
        if not isinstance(p.get("style"), str):
            raise DataError(source, "a style part needs 'style': a style name", where=where)
        w = p.get("cfg_weight", 1.0)
        if not is_finite_number(w) \
                or not CFG_RANGE[0] <= w <= CFG_RANGE[1]:
            raise DataError(source, f"'cfg_weight' must be a number in [{CFG_RANGE[0]:g}, {CFG_RANGE[1]:g}], got {w!r}",
                            where=f"{where}.cfg_weight")
    if kind == "masked":
        parts = p.get("parts")
        if not isinstance(parts, list) or not parts:
            raise DataError(source, "a masked part needs a non-empty 'parts' list", where=where)
        for i, q in enumerate(parts):
            w = f"{where}.parts[{i}]"
            if not isinstance(q, dict) or set(q) - {"groups", "recipe"} or "recipe" not in q:
                raise DataError(source, "each masked part is {\"groups\": [...], \"recipe\": {...}}", where=w)
            if not isinstance(q.get("groups"), list) or not q["groups"] or \
                    not all(isinstance(g, str) for g in q["groups"]):
                raise DataError(source, "'groups' must be a non-empty list of body group names", where=w)
            _check_part(q["recipe"], source, f"{w}.recipe", depth + 1)
        if "rest" in p:
            _check_part(p["rest"], source, f"{where}.rest", depth + 1)


def check_recipe(part: dict, styles: list[str], layout, spec) -> None:
    """Refuse (ConfigError) what ``compile_recipe`` would refuse on a prior with these styles and this
    feature layout, without the prior: a style it lacks, a body group the character lacks, masks that
    overlap, channels no part claims and no 'rest' fills. For the editor and the queue, which read
    only the checkpoint's header, so a recipe is refused where it is made, not when a job starts."""
    _check_part(part, "<recipe>", "root")
    _check_tree(part, styles, layout, spec)


def _check_tree(part: dict, styles: list[str], layout, spec) -> None:
    from core.diffusion.prior import style_index

    if part["kind"] == "style":
        style_index(styles, part["style"])
    elif part["kind"] == "masked":
        masks = _masks(part, layout, spec)
        for q in part["parts"]:
            _check_tree(q["recipe"], styles, layout, spec)
        if len(masks) > len(part["parts"]):  # a rest the parts leave channels for (else it is never used)
            _check_tree(part["rest"], styles, layout, spec)


def _masks(part: dict, layout, spec) -> list[np.ndarray]:
    """A masked part's channel masks: one per part, then the rest's (the channels no part claims) if any."""
    claimed = np.zeros(layout.per_frame, dtype=bool)
    masks = []
    for i, q in enumerate(part["parts"]):
        try:
            m = layout.group_mask(spec, q["groups"])
        except (ValueError, KeyError) as exc:
            raise ConfigError(f"recipe part {i}: {exc}") from None
        if (m & claimed).any():
            raise ConfigError(f"recipe part {i} ({', '.join(q['groups'])}) overlaps an earlier part's channels; "
                              "masks must not overlap")
        claimed |= m
        masks.append(m)
    if not claimed.all():
        if "rest" not in part:
            raise ConfigError(f"the masks cover {int(claimed.sum())} of {layout.per_frame} feature channels; "
                              "add parts for the rest or a 'rest' recipe")
        masks.append(~claimed)
    return masks


def compile_recipe(part: dict, prior, spec) -> EpsFn:
    """The ε-function of a part tree on a loaded prior (``check_recipe`` first)."""
    check_recipe(part, prior.styles, prior.layout, spec)
    return _compile(part, prior, spec)


def _compile(part: dict, prior, spec) -> EpsFn:
    kind = part["kind"]
    if kind == "uncond":
        return prior.eps_fn(None)
    if kind == "style":
        return prior.eps_fn(part["style"], float(part.get("cfg_weight", 1.0)))
    masks = _masks(part, prior.layout, spec)
    fns = [_compile(q["recipe"], prior, spec) for q in part["parts"]]
    if len(masks) > len(fns):
        fns.append(_compile(part["rest"], prior, spec))
    mask_t = torch.as_tensor(np.stack(masks), dtype=torch.float32)  # (P, C)

    def composed(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        out = torch.zeros_like(x)
        for fn, m in zip(fns, mask_t):
            out = out + fn(x, t) * m.to(x.dtype)
        return out

    return composed


def recipe_styles(part: dict) -> set[str]:
    if part.get("kind") == "style":
        return {part["style"]}
    if part.get("kind") == "masked":
        out: set[str] = set()
        for q in part["parts"]:
            out |= recipe_styles(q["recipe"])
        if "rest" in part:
            out |= recipe_styles(part["rest"])
        return out
    return set()
