"""Render the documentation's contact sheets from the shared corpus (python scripts/make_docs_images.py)."""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from core.character.humanoid import humanoid  # noqa: E402
from core.motion.deepmimic import load_deepmimic  # noqa: E402
from core.motion.retarget import retarget_file  # noqa: E402
from core.paths import data_dir  # noqa: E402
from viewers.offscreen import contact_sheet  # noqa: E402


def main() -> int:
    root = data_dir()
    if root is None:
        print("make_docs_images: the shared corpus is not available (set SMP_DATA_DIR)")
        return 1
    spec = humanoid()
    docs = ROOT / "docs"
    bn = root / "motions/bandai_namco/data"
    retargeted = [
        ("Bandai Namco walk (normal), retargeted", retarget_file(bn / "dataset-1_walk_normal_001.bvh", spec)),
        ("Bandai Namco run (normal), retargeted", retarget_file(bn / "dataset-1_run_normal_001.bvh", spec)),
        ("CMU 02_01 walk, retargeted", retarget_file(root / "motions/cmu/cmu_02_01_walk.bvh", spec)),
    ]
    print(contact_sheet(retargeted, docs / "contact_sheet_retargeted_walk_run.png"))
    dm = root / "motions/deepmimic/motions"
    native = [("DeepMimic walk", load_deepmimic(dm / "humanoid3d_walk.txt", spec)),
              ("DeepMimic run", load_deepmimic(dm / "humanoid3d_run.txt", spec))]
    print(contact_sheet(native, docs / "contact_sheet_deepmimic_walk_run.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
