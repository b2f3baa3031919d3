"""The project's own motion format: one ``.npz`` of plain arrays plus a JSON header.

Loaded with ``allow_pickle=False``, so a file from a stranger cannot run code.
"""
from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from core.errors import DataError
from core.files import atomic_write_bytes
from core.motion.motion import Motion

FORMAT = "smp-motion"
VERSION = 1
SUFFIX = ".npz"
MAX_ELEMENTS = 50_000_000  # per array: hours of motion; a bigger one is refused before it is read


def save_motion(motion: Motion, path: str | Path) -> Path:
    path = Path(path)
    header = {"format": FORMAT, "version": VERSION, "fps": motion.fps, "loop": motion.loop,
              "name": motion.name, "character_id": motion.character_id, "meta": motion.meta}
    buf = io.BytesIO()
    np.savez(buf, header=np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8),
             root_pos=motion.root_pos, root_rot=motion.root_rot, joint_rot=motion.joint_rot)
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_motion_npz(path: str | Path) -> Motion:
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):  # a bare .npy array
            raise DataError(path, "not an .npz archive of arrays; not an SMP motion file")
        with z:
            _check_array_sizes(z, path)
            names = set(z.files)
            need = {"header", "root_pos", "root_rot", "joint_rot"}
            if not need <= names:
                raise DataError(path, f"missing arrays {sorted(need - names)}; not an SMP motion file")
            raw_header = z["header"]
            if raw_header.dtype.kind not in "biu":  # the header is JSON text stored as bytes
                raise DataError(path, f"the header array has dtype {raw_header.dtype}; expected bytes of JSON text")
            header = json.loads(bytes(raw_header.astype(np.uint8)).decode("utf-8"))
            raw = {k: z[k] for k in ("root_pos", "root_rot", "joint_rot")}
            for k, a in raw.items():
                if a.dtype.kind not in "biuf":  # complex, strings, dates: not pose numbers
                    raise DataError(path, f"array {k!r} has dtype {a.dtype}; expected real numbers")
            arrays = {k: np.array(a, dtype=float) for k, a in raw.items()}
    except DataError:
        raise
    except FileNotFoundError:
        raise DataError(path, "file not found") from None
    except (OSError, ValueError, TypeError, zipfile.BadZipFile, UnicodeDecodeError, json.JSONDecodeError, EOFError,
            MemoryError, RecursionError) as exc:
        raise DataError(path, f"not a readable SMP motion file ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise DataError(path, f"header field 'format' must be {FORMAT!r}", where="header")
    if header.get("version") != VERSION:
        raise DataError(path, f"unsupported version {header.get('version')!r}; this build reads {VERSION}",
                        where="header field 'version'")
    try:
        m = Motion(fps=float(header["fps"]), loop=str(header["loop"]), name=str(header.get("name", "")),
                   character_id=str(header["character_id"]), meta=dict(header.get("meta", {})), **arrays)
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(path, f"bad header ({exc})", where="header") from None
    return m.validated(str(path))


def _check_array_sizes(z, path: Path) -> None:
    """Read each array's .npy header (not its data) and refuse absurd sizes before allocating."""
    from numpy.lib import format as npf

    for entry in z.zip.namelist():
        with z.zip.open(entry) as f:
            version = npf.read_magic(f)
            if version == (1, 0):
                shape, _, _ = npf.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, _, _ = npf.read_array_header_2_0(f)
            else:
                raise DataError(path, f"array {entry!r} uses .npy format {version}; not an SMP motion file")
        if int(np.prod(shape, dtype=object)) > MAX_ELEMENTS:
            raise DataError(path, f"array {entry!r} declares shape {shape}, more than {MAX_ELEMENTS} values")
