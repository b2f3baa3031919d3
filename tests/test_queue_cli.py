"""The headless queue: jobs added from the command line run in real worker processes."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run(*args):
    return subprocess.run([sys.executable, str(ROOT / "main.py"), *args], capture_output=True, text=True,
                          timeout=400, cwd=ROOT)


def test_add_run_list(tmp_path):
    runs = str(tmp_path / "runs")
    r = run("queue", "--runs", runs, "add", "--task", "target_speed", "--iterations", "2", "--envs", "4",
            "--w-prior", "0", "--w-task", "1")
    assert r.returncode == 0, r.stderr
    r = run("queue", "--runs", runs, "run", "--poll-seconds", "0.5")
    assert r.returncode == 0, r.stderr + r.stdout
    assert "1 finished" in r.stdout
    r = run("queue", "--runs", runs, "list")
    assert "finished" in r.stdout
    q = json.loads((tmp_path / "runs/queue.json").read_text())
    run_dir = Path(q["jobs"][0]["run_dir"])
    metrics = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [m["iteration"] for m in metrics] == [1, 2]
    assert any((run_dir / "checkpoints").iterdir())


def test_unreachable_ray_address_fails_fast_and_keeps_the_queue(tmp_path):
    runs = str(tmp_path / "runs")
    run("queue", "--runs", runs, "add", "--task", "target_speed", "--on-ray")
    before = (tmp_path / "runs/queue.json").read_text()
    r = run("queue", "--runs", runs, "run", "--ray", "127.0.0.1:1")
    assert r.returncode == 2 and "127.0.0.1:1" in r.stderr and "Traceback" not in r.stderr
    assert (tmp_path / "runs/queue.json").read_text() == before
