"""Run every command the README and docs give, as a new user would, and report what happened.

    python scripts/check_docs.py                       # README.md and docs/*.md
    python scripts/check_docs.py README.md docs/guide.md --budget 30

A command is a line in a fenced block marked ```sh (other blocks are illustrations: usage
synopses, Python snippets, diagrams). The commands run one after another, in order, with bash,
in a scratch copy of the project (the files git would commit, plus ``.venv`` linked in), with
``SMP_DATA_DIR`` pointing nowhere and a fresh ``HOME``: a clone on a machine without the shared
corpus and without earlier settings. Nothing in this checkout is touched.

Outcomes: ``ok`` (exit 0); ``running`` (a long command such as a training or the studio itself
still going after ``--budget`` seconds, with output and no error in it; it is stopped there);
``FAILED`` (a non-zero exit, or an error printed before the budget ran out); ``skipped`` with a
reason (``./scripts/test``, which runs this very check inside the suite, and ``.ci/run``).
Exit status 1 if anything failed.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SKIP = {
    "./scripts/test": "runs the suite that runs this check (CI runs it through .ci/run)",
    ".ci/run": "installs system packages; CI runs it on a clean clone",
}
# Installing into the linked .venv would re-point its editable install at the scratch copy
# (which is deleted afterwards) and break the checkout's own environment.
SKIP_ANYWHERE = {"pip install": "changes the shared .venv; scripts/setup and .ci/run install the same"}
ERROR_MARKS = ("Traceback (most recent call last)", "error:")


@dataclass
class Command:
    file: str
    line: int
    text: str


@dataclass
class Outcome:
    command: Command
    status: str  # ok | running | FAILED | skipped
    seconds: float
    detail: str = ""


def commands_in(path: Path) -> list[Command]:
    """The commands of a Markdown file's ```sh blocks (comments dropped, backslash lines joined)."""
    out: list[Command] = []
    in_sh = False
    pending, start = "", 0
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        fence = re.match(r"^\s*```(\w*)", line)
        if fence:
            in_sh = not in_sh and fence.group(1) in ("sh", "bash", "shell")
            continue
        if not in_sh:
            continue
        text = re.sub(r"\s+#.*$", "", line).strip()
        if not text or text.startswith("#"):
            continue
        if not pending:
            start = i
        if text.endswith("\\"):
            pending += text[:-1] + " "
            continue
        out.append(Command(str(path.relative_to(ROOT)), start, pending + text))
        pending = ""
    return out


def scratch_copy(dest: Path) -> Path:
    """The files git would commit (tracked and new, not ignored) copied to ``dest``; .venv linked."""
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if not src.is_file():
            continue  # deleted in the working tree
        dst = dest / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst)
    if (ROOT / ".venv").exists():
        (dest / ".venv").symlink_to(ROOT / ".venv")
    return dest


def fresh_user_env(scratch: Path) -> dict:
    env = dict(os.environ)
    home = scratch / ".home"
    home.mkdir(exist_ok=True)
    env.update(HOME=str(home), XDG_CONFIG_HOME=str(home / ".config"), SMP_DATA_DIR=str(scratch / ".no-corpus"),
               PYTHONDONTWRITEBYTECODE="1")
    env.pop("SMP_RUNS_DIR", None)
    if not env.get("DISPLAY"):
        env.setdefault("QT_QPA_PLATFORM", "offscreen")
    return env


def run_one(cmd: Command, cwd: Path, env: dict, budget: float) -> Outcome:
    for prefix, why in SKIP.items():
        if cmd.text == prefix or cmd.text.startswith(prefix + " "):
            return Outcome(cmd, "skipped", 0.0, why)
    for part, why in SKIP_ANYWHERE.items():
        if part in cmd.text:
            return Outcome(cmd, "skipped", 0.0, why)
    log = tempfile.TemporaryFile()
    t0 = time.monotonic()
    proc = subprocess.Popen(["bash", "-c", cmd.text], cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        rc = proc.wait(timeout=budget)
    except subprocess.TimeoutExpired:
        rc = None
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    seconds = time.monotonic() - t0
    log.seek(0)
    text = log.read().decode(errors="replace")
    tail = "\n".join(text.strip().splitlines()[-6:])
    if rc == 0:
        return Outcome(cmd, "ok", seconds)
    if rc is None:
        if any(m in text for m in ERROR_MARKS):
            return Outcome(cmd, "FAILED", seconds, "error printed while running:\n" + tail)
        return Outcome(cmd, "running", seconds, f"still going after {budget:.0f} s; stopped")
    return Outcome(cmd, "FAILED", seconds, f"exit {rc}:\n{tail}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", help="Markdown files (default: README.md and docs/*.md)")
    ap.add_argument("--budget", type=float, default=60.0, help="seconds before a long command counts as running")
    ap.add_argument("--keep", action="store_true", help="keep the scratch copy (its path is printed)")
    args = ap.parse_args(argv)

    paths = [ROOT / f for f in args.files] or [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        print(f"error: no such file: {', '.join(missing)}", file=sys.stderr)
        return 2
    cmds = [c for p in paths for c in commands_in(p)]
    # The scratch copy shares this folder's .venv. Brought up to date from here first, it is current
    # for the copy too (same pyproject.toml, same packages), so the copy's ./scripts/run never
    # reinstalls: that would point the editable install at the scratch folder, deleted below.
    if (ROOT / ".venv").exists() and subprocess.run([str(ROOT / "scripts" / "setup")], cwd=ROOT).returncode:
        print("error: scripts/setup failed (above); the commands were not run", file=sys.stderr)
        return 2
    scratch = Path(tempfile.mkdtemp(prefix="smp-docs-"))
    try:
        work = scratch_copy(scratch / "smp-studio")
        env = fresh_user_env(work)
        outcomes = []
        for c in cmds:
            o = run_one(c, work, env, args.budget)
            outcomes.append(o)
            print(f"{o.status:8s} {o.seconds:6.1f} s  {c.file}:{c.line}  {c.text}", flush=True)
            if o.detail and o.status != "running":
                print("         " + o.detail.replace("\n", "\n         "), flush=True)
    finally:
        if args.keep:
            print(f"scratch copy kept at {scratch}")
        else:
            shutil.rmtree(scratch, ignore_errors=True)
    failed = [o for o in outcomes if o.status == "FAILED"]
    counts = {s: sum(o.status == s for o in outcomes) for s in ("ok", "running", "skipped", "FAILED")}
    print(f"{len(outcomes)} commands from {len(paths)} files: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    return 1 if failed or not outcomes else 0


if __name__ == "__main__":
    sys.exit(main())
