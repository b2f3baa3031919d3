"""BVH (Biovision Hierarchy) motion files: a strict, robust parser for any skeleton.

The parser accepts the de facto standard layout (``HIERARCHY`` with nested ``ROOT`` /
``JOINT`` / ``End Site`` blocks, then ``MOTION``, ``Frames:``, ``Frame Time:`` and one line of
channel values per frame) for any joint names, any nesting, any per-joint channel set of
0..6 channels in any order, and several roots.  Every problem with the input is raised as a
:class:`core.errors.DataError` naming the file, the line (and frame) and what was expected;
no other exception type escapes :func:`parse_bvh` or :func:`load_bvh`.

Keywords and channel names are matched case-insensitively (channel names are stored in
their canonical spelling); braces may share a line with their keyword; UTF-8 (with or
without BOM) or Latin-1 text, with LF, CRLF or CR line ends, is accepted.  Joints are
numbered in file order and frame values are stored exactly as written.

The result is a :class:`BvhClip` holding a :class:`BvhSkeleton`.  That data model and its
conventions (file units, ``(w, x, y, z)`` quaternions, intrinsic rotation order, joint and
column order) live in :mod:`core.motion.bvh_clip`; its public names are re-exported here.
"""
from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from core.errors import DataError
from core.motion.bvh_clip import CHANNEL_NAMES, BvhClip, BvhSkeleton, rest_global_positions

__all__ = [
    "BvhSkeleton",
    "BvhClip",
    "load_bvh",
    "parse_bvh",
    "rest_global_positions",
    "CHANNEL_NAMES",
    "MAX_DEPTH",
]

_CANONICAL_CHANNEL = {n.lower(): n for n in CHANNEL_NAMES}

#: Deepest joint nesting accepted (the parser is iterative; this bounds silly inputs).
MAX_DEPTH = 256
#: Most joints accepted in one hierarchy.
MAX_JOINTS = 100_000
#: Most frame values (frames x channels) accepted in one clip (~4 GiB of float64).
MAX_VALUES = 500_000_000

_FLOAT_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")
_NONFINITE_RE = re.compile(r"[+-]?(?:nan|inf|infinity)\Z", re.IGNORECASE)
_FRAMES_RE = re.compile(r"\s*frames\s*:\s*(.*?)\s*\Z", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"\s*frame\s+time\s*:\s*(.*?)\s*\Z", re.IGNORECASE)
_TOKEN_RE = re.compile(r"[{}]|[^\s{}]+")


# ----------------------------------------------------------------------------------------
# loading
# ----------------------------------------------------------------------------------------


def load_bvh(path: str | Path) -> BvhClip:
    """Read and parse a BVH file; every problem is a DataError naming the file."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise DataError(p, "file not found") from None
    except IsADirectoryError:
        raise DataError(p, "is a directory, not a BVH file") from None
    except (OSError, ValueError) as e:  # permission, I/O error, bad path characters
        raise DataError(p, f"cannot read file ({e.__class__.__name__}: {e})") from None
    text = _decode(data, str(p))
    return parse_bvh(text, source=str(p))


def _decode(data: bytes, source: str) -> str:
    """UTF-8 (with or without BOM); else Latin-1 when the bytes still look like text."""
    bad = re.search(rb"[\x00-\x08\x0e-\x1f\x7f]", data)
    if bad:
        line = data.count(b"\n", 0, bad.start()) + 1
        raise DataError(
            source,
            f"not a text file (control byte 0x{data[bad.start()]:02x}); expected BVH text",
            f"line {line}",
        )
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("latin-1")


class _Tokens:
    """Hierarchy tokens ``(text, line)``, read lazily; stops before the MOTION line."""

    def __init__(self, lines: list[str]):
        self._lines = lines
        self._row = 0  # next line to tokenize
        self._buf: list[tuple[str, int]] = []
        self._pos = 0
        self.motion_line: int | None = None  # 0-based index of the MOTION line
        self.last_line = 1  # 1-based number of the last non-blank line read
        self.rest_after_motion: list[str] = []  # tokens after MOTION on its line

    def _fill(self) -> bool:
        while self._pos >= len(self._buf):
            if self.motion_line is not None or self._row >= len(self._lines):
                return False
            row = self._row
            self._row += 1
            toks = _TOKEN_RE.findall(self._lines[row])
            if toks and toks[0].upper() == "MOTION":
                self.motion_line = row
                self.rest_after_motion = toks[1:]
                return False
            self._buf = [(t, row + 1) for t in toks]
            self._pos = 0
            if toks:
                self.last_line = row + 1
        return True

    def next(self) -> tuple[str, int] | None:
        if not self._fill():
            return None
        tok = self._buf[self._pos]
        self._pos += 1
        return tok

    def rest_of_line(self, line: int) -> list[str]:
        """The remaining tokens of ``line`` that are not braces (braces stay queued)."""
        out = []
        while self._pos < len(self._buf) and self._buf[self._pos][1] == line:
            t = self._buf[self._pos][0]
            if t in "{}":
                break
            out.append(t)
            self._pos += 1
        return out


def _show(tok: str, limit: int = 40) -> str:
    return repr(tok if len(tok) <= limit else tok[:limit] + "...")


def _parse_number(tok: str, source: str, line: int, what: str) -> float:
    if _FLOAT_RE.match(tok):
        try:
            v = float(tok)
        except (ValueError, OverflowError):  # pragma: no cover - regex guards this
            v = float("nan")
        if np.isfinite(v):
            return v
        raise DataError(source, f"{what} value {_show(tok)} overflows to infinity", f"line {line}")
    if _NONFINITE_RE.match(tok):
        raise DataError(source, f"{what} value {_show(tok)} is not finite", f"line {line}")
    raise DataError(source, f"{what} value {_show(tok)} is not a number", f"line {line}")


def parse_bvh(text: str, source: str = "<string>") -> BvhClip:
    """Parse BVH text.  ``source`` names the file in error messages.

    Raises DataError (and nothing else) for any malformed input.
    """
    source = str(source)
    if not isinstance(text, str):
        raise DataError(source, f"expected BVH text (str), got {type(text).__name__}")
    if text.startswith("\ufeff"):
        text = text[1:]
    if "\r" in text:  # CRLF or old-Mac CR line ends
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    try:
        skeleton, tokens = _parse_hierarchy(lines, source)
        frame_time, frames = _parse_motion(lines, tokens, skeleton, source)
    except MemoryError:
        raise DataError(source, "file too large to parse in memory") from None
    except RecursionError:  # pragma: no cover - the parser is iterative
        raise DataError(source, "structure nested too deeply") from None
    return BvhClip(source=source, skeleton=skeleton, frame_time=frame_time, frames=frames)


def _parse_hierarchy(lines: list[str], source: str):
    tok = _Tokens(lines)

    def err(problem: str, line: int | None) -> DataError:
        return DataError(source, problem, f"line {line}" if line else None)

    first = tok.next()
    if first is None:
        if tok.motion_line is not None:
            raise err("missing HIERARCHY section before MOTION", tok.motion_line + 1)
        raise DataError(source, "empty file; expected a BVH file starting with 'HIERARCHY'",
                        "line 1")
    if first[0].upper() != "HIERARCHY":
        raise err(f"expected 'HIERARCHY' at the start of the file, found {_show(first[0])}",
                  first[1])
    rest = tok.rest_of_line(first[1])
    if rest:
        raise err(f"unexpected {_show(rest[0])} after HIERARCHY", first[1])

    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float] | None] = []
    channels: list[tuple[str, ...] | None] = []
    end_sites: dict[int, np.ndarray] = {}
    name_line: dict[str, int] = {}
    # open blocks: [kind ("joint" | "end"), joint index, opening line, end-site offset]
    stack: list[list] = []

    def read_offset(line: int) -> tuple[float, float, float]:
        vals = tok.rest_of_line(line)
        if len(vals) != 3:
            raise err(f"OFFSET needs 3 numbers, got {len(vals)}", line)
        x, y, z = (_parse_number(v, source, line, "OFFSET") for v in vals)
        return (x, y, z)

    def open_brace(owner: str, line: int) -> None:
        nxt = tok.next()
        if nxt is None or nxt[0] != "{":
            found = "end of hierarchy" if nxt is None else _show(nxt[0])
            raise err(f"expected '{{' to open {owner}, found {found}",
                      line if nxt is None else nxt[1])

    def new_joint(kind: str, line: int) -> None:
        name_toks = tok.rest_of_line(line)
        if not name_toks:
            raise err(f"{kind} without a name", line)
        name = " ".join(name_toks)
        if name in name_line:
            raise err(f"duplicate joint name {name!r} (first defined at line {name_line[name]})",
                      line)
        if len(names) >= MAX_JOINTS:
            raise err(f"more than {MAX_JOINTS} joints", line)
        if len(stack) >= MAX_DEPTH:
            raise err(f"joints nested deeper than {MAX_DEPTH} levels", line)
        parent = stack[-1][1] if stack else -1
        name_line[name] = line
        names.append(name)
        parents.append(parent)
        offsets.append(None)
        channels.append(None)
        open_brace(f"{kind} {name!r}", line)
        stack.append(["joint", len(names) - 1, line, None])

    roots = 0
    while True:
        t = tok.next()
        if t is None:
            break
        word, line = t
        up = word.upper()
        if not stack:
            if up == "ROOT":
                new_joint("ROOT", line)
                roots += 1
                continue
            if word == "}":
                raise err("unbalanced braces: '}' without a matching '{'", line)
            if up in ("JOINT", "OFFSET", "CHANNELS", "END"):
                raise err(f"{word} outside of any ROOT block", line)
            raise err(f"unknown keyword {_show(word)}; expected ROOT or MOTION", line)

        top = stack[-1]
        if top[0] == "end":
            if up == "OFFSET":
                if top[3] is not None:
                    raise err("End Site has more than one OFFSET", line)
                top[3] = read_offset(line)
            elif word == "}":
                if top[3] is None:
                    raise err(f"End Site opened at line {top[2]} has no OFFSET", line)
                end_sites[top[1]] = np.array(top[3], dtype=np.float64)
                stack.pop()
            elif word == "{":
                raise err("unexpected '{' inside End Site", line)
            else:
                raise err(f"unexpected {_show(word)} inside End Site (expected OFFSET or '}}')",
                          line)
            continue

        j = top[1]
        if up == "OFFSET":
            if offsets[j] is not None:
                raise err(f"joint {names[j]!r} has more than one OFFSET", line)
            offsets[j] = read_offset(line)
        elif up == "CHANNELS":
            if channels[j] is not None:
                raise err(f"joint {names[j]!r} has more than one CHANNELS line", line)
            channels[j] = _read_channels(tok.rest_of_line(line), names[j], source, line)
        elif up == "JOINT":
            new_joint("JOINT", line)
        elif up == "END":
            site = tok.rest_of_line(line)
            if not site or site[0].upper() != "SITE":
                raise err("expected 'End Site'", line)
            if j in end_sites:
                raise err(f"joint {names[j]!r} has more than one End Site", line)
            if len(stack) >= MAX_DEPTH:
                raise err(f"joints nested deeper than {MAX_DEPTH} levels", line)
            open_brace("End Site", line)
            stack.append(["end", j, line, None])
        elif word == "}":
            if offsets[j] is None:
                raise err(f"joint {names[j]!r} (line {top[2]}) has no OFFSET", line)
            if channels[j] is None:
                channels[j] = ()
            stack.pop()
        elif word == "{":
            raise err(f"unexpected '{{' inside joint {names[j]!r}", line)
        elif up == "ROOT":
            raise err(f"ROOT inside joint {names[j]!r}; is a '}}' missing?", line)
        elif up == "HIERARCHY":
            raise err("HIERARCHY appears twice", line)
        else:
            raise err(f"unknown keyword {_show(word)} in joint {names[j]!r} "
                      "(expected OFFSET, CHANNELS, JOINT, End Site or '}')", line)

    if stack:
        kind, j, opened, _ = stack[-1]
        what = "End Site" if kind == "end" else f"joint {names[j]!r}"
        where = (f"line {tok.motion_line + 1}" if tok.motion_line is not None
                 else f"line {tok.last_line}")
        raise DataError(source, f"unbalanced braces: {what} opened at line {opened} is not "
                        f"closed ({len(stack)} '}}' missing)", where)
    if roots == 0:
        where = (f"line {tok.motion_line + 1}" if tok.motion_line is not None
                 else f"line {tok.last_line}")
        raise DataError(source, "HIERARCHY has no ROOT joint", where)
    if tok.motion_line is None:
        raise DataError(source, "missing MOTION section after the hierarchy",
                        f"line {tok.last_line}")
    extra = tok.rest_after_motion
    if extra:
        raise err(f"unexpected {_show(extra[0])} after MOTION", tok.motion_line + 1)

    skeleton = BvhSkeleton(
        names=tuple(names),
        parents=tuple(parents),
        offsets=np.array(offsets, dtype=np.float64).reshape(len(names), 3),
        channels=tuple(channels),  # type: ignore[arg-type]
        end_sites=end_sites,
    )
    return skeleton, tok


def _read_channels(vals: list[str], joint: str, source: str, line: int) -> tuple[str, ...]:
    def err(problem: str) -> DataError:
        return DataError(source, f"joint {joint!r}: {problem}", f"line {line}")

    if not vals:
        raise err("CHANNELS needs a count and channel names")
    if not re.fullmatch(r"[0-9]{1,6}", vals[0]):
        raise err(f"CHANNELS count {_show(vals[0])} is not an integer from 0 to 6")
    n = int(vals[0])
    if n > 6:
        raise err(f"CHANNELS count {n} is out of range (0 to 6)")
    listed = vals[1:]
    if len(listed) != n:
        raise err(f"CHANNELS declares {n} channels but lists {len(listed)}")
    out = []
    for c in listed:
        canon = _CANONICAL_CHANNEL.get(c.lower())
        if canon is None:
            raise err(f"unknown channel name {_show(c)} (expected one of "
                      f"{', '.join(CHANNEL_NAMES)})")
        if canon in out:
            raise err(f"channel {canon} listed twice")
        out.append(canon)
    return tuple(out)


def _parse_motion(lines: list[str], tok: _Tokens, skeleton: BvhSkeleton, source: str):
    assert tok.motion_line is not None
    n_lines = len(lines)
    row = tok.motion_line + 1

    def next_nonblank(r: int) -> int:
        while r < n_lines and not lines[r].strip():
            r += 1
        return r

    # Frames:
    row = next_nonblank(row)
    if row >= n_lines:
        raise DataError(source, "missing 'Frames:' line after MOTION", f"line {tok.motion_line + 1}")
    m = _FRAMES_RE.match(lines[row])
    if not m:
        raise DataError(source, f"expected 'Frames: <count>' after MOTION, found "
                        f"{_show(lines[row].strip())}", f"line {row + 1}")
    frames_line = row + 1
    count_tok = m.group(1)
    if not re.fullmatch(r"\+?[0-9]+", count_tok):
        raise DataError(source, f"'Frames:' value {_show(count_tok)} is not a non-negative "
                        "integer", f"line {frames_line}")
    digits = count_tok.lstrip("+").lstrip("0") or "0"
    if len(digits) > 15:
        raise DataError(source, f"'Frames:' value {_show(count_tok)} is implausibly large",
                        f"line {frames_line}")
    n_frames = int(digits)
    if n_frames == 0:
        raise DataError(source, "no frames ('Frames: 0'); a clip needs at least one frame",
                        f"line {frames_line}")

    # Frame Time:
    row = next_nonblank(row + 1)
    if row >= n_lines:
        raise DataError(source, "missing 'Frame Time:' line after 'Frames:'",
                        f"line {frames_line}")
    m = _FRAME_TIME_RE.match(lines[row])
    if not m:
        raise DataError(source, f"expected 'Frame Time: <seconds>' after 'Frames:', found "
                        f"{_show(lines[row].strip())}", f"line {row + 1}")
    ft_line = row + 1
    ft_tok = m.group(1)
    if not ft_tok:
        raise DataError(source, "'Frame Time:' has no value", f"line {ft_line}")
    frame_time = _parse_number(ft_tok, source, ft_line, "'Frame Time:'")
    if frame_time <= 0:
        raise DataError(source, f"'Frame Time:' must be positive seconds, got {ft_tok}",
                        f"line {ft_line}")

    n_ch = skeleton.num_channels
    if n_ch == 0:
        raise DataError(source, "the hierarchy declares no channels, so frames carry no data",
                        f"line {frames_line}")

    # frame lines: every non-blank line after Frame Time
    body = [(r, lines[r]) for r in range(row + 1, n_lines) if lines[r].strip()]
    if len(body) < n_frames:
        where = f"line {body[-1][0] + 1 if body else ft_line}"
        raise DataError(source, f"truncated: 'Frames: {n_frames}' (line {frames_line}) but only "
                        f"{len(body)} frame lines follow", where)
    if len(body) > n_frames:
        r = body[n_frames][0]
        raise DataError(source, f"'Frames: {n_frames}' (line {frames_line}) but "
                        f"{len(body)} frame lines follow; extra data starts at frame "
                        f"{n_frames + 1}", f"line {r + 1}")
    if n_frames * n_ch > MAX_VALUES:
        raise DataError(source, f"{n_frames} frames x {n_ch} channels is too large "
                        f"(limit {MAX_VALUES} values)", f"line {frames_line}")

    out = np.empty((n_frames, n_ch), dtype=np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for f, (r, text) in enumerate(body):
            try:
                vals = np.fromstring(text, dtype=np.float64, sep=" ")
            except (ValueError, DeprecationWarning):
                vals = None
            if vals is None or vals.shape[0] != n_ch:
                vals = _slow_frame_values(text, f, r, n_ch, skeleton, source)
            out[f] = vals
    if not np.isfinite(out).all():
        f, c = np.argwhere(~np.isfinite(out))[0]
        r = body[f][0]
        raise DataError(source, f"value {out[f, c]} in {skeleton.channel_label(int(c))} "
                        f"(column {c + 1}) is not finite", f"line {r + 1} (frame {f + 1})")
    out.flags.writeable = False
    return frame_time, out


def _slow_frame_values(text: str, f: int, r: int, n_ch: int, skeleton: BvhSkeleton,
                       source: str) -> np.ndarray:
    """Token-by-token parse of one frame line (used when the fast path fails): returns the
    values, or raises a DataError that points at the bad value or the wrong count."""
    where = f"line {r + 1} (frame {f + 1})"
    toks = text.split()
    for c, t in enumerate(toks[:n_ch]):
        if not _FLOAT_RE.match(t) and not _NONFINITE_RE.match(t):
            raise DataError(source, f"value {_show(t)} in {skeleton.channel_label(c)} "
                            f"(column {c + 1}) is not a number", where)
    if len(toks) != n_ch:
        raise DataError(source, f"wrong number of values: expected {n_ch}, got {len(toks)}",
                        where)
    return np.array([float(t) for t in toks], dtype=np.float64)
