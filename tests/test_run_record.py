"""Run records: what docs/results.md says about a run outlives the run folder it was made from."""
import json
import shutil
from pathlib import Path

import pytest

from core.errors import DataError
from core.jobs.run_dir import RunDir
from core.jobs.run_record import FROM_FOLDER, collect_records, read_record, record_from_run, write_record
from core.rl.config import TrainerConfig
from core.rl.evaluate import evaluate
from core.rl.trainer import train
from script_helpers import load_script

def _make_results():
    return load_script("make_results")


def _tiny_run(out: Path, iterations: int = 2) -> TrainerConfig:
    cfg = TrainerConfig(out=str(out), task="target_speed", reward="none", num_envs=4, rollout_steps=8,
                        iterations=iterations, threads=1, seed=3, episode_seconds=2.0,
                        ppo=dict(actor_hidden=[16], critic_hidden=[16]))
    train(cfg)
    return cfg


@pytest.fixture(scope="module")
def evaluated_run(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    cfg = _tiny_run(runs / "target_speed_no_prior_cpu")
    ev = evaluate(cfg.out, episodes=4)
    return runs, cfg, ev


def test_record_holds_what_the_results_report(evaluated_run, tmp_path):
    runs, cfg, ev = evaluated_run
    rec = record_from_run(RunDir(cfg.out))
    assert rec["source"] == FROM_FOLDER and rec["run"] == "target_speed_no_prior_cpu"
    assert rec["iterations"] == 2 and rec["samples"] == 64 and rec["config"]["seed"] == 3
    (e,) = rec["evals"]
    assert e["iteration"] == 2 and e["normalized_task_return"] == ev["normalized_task_return"]
    assert e["trained"]["iterations"] == 2 and e["trained"]["samples"] == 64 and e["trained"]["cpu_hours"] > 0
    assert "dtw_position_error_per_env" not in e  # lists stay in the folder
    assert len(rec["curve"]["samples"]) == 1  # two iterations: one mean over both
    task = [r["reward_task_mean"] for r in RunDir(cfg.out).metrics()]
    assert rec["last"]["reward_task_mean"] == pytest.approx(sum(task) / 2)
    assert rec["curve"]["reward_task_mean"] == [pytest.approx(sum(task) / 2, rel=1e-4)]
    path = tmp_path / "r.json"
    assert write_record(path, rec) is True
    assert write_record(path, rec) is False  # unchanged: the file is left alone
    assert read_record(path) == json.loads(json.dumps(rec))


def test_a_lost_run_folder_is_reported_from_its_record(evaluated_run, tmp_path):
    mr = _make_results()
    runs, cfg, _ = evaluated_run
    mine = tmp_path / "runs"
    shutil.copytree(runs, mine)
    records = tmp_path / "records"
    before = mr.build_text(collect_records(mine, records))
    row = next(line for line in before.splitlines() if "`target_speed_no_prior_cpu`" in line and "| 2 |" in line)
    shutil.rmtree(mine / "target_speed_no_prior_cpu")
    recs = collect_records(mine, records)
    assert mr.build_text(recs) == before  # the same row, from the record
    assert row in before
    section = mr.records_section(recs, mine, tmp_path)
    assert "| run folder | `target_speed_no_prior_cpu` |" in section


def test_a_run_started_again_keeps_the_earlier_record(evaluated_run, tmp_path):
    runs, cfg, _ = evaluated_run
    records = tmp_path / "records"
    collect_records(runs, records)
    again = tmp_path / "again"
    _tiny_run(again / "target_speed_no_prior_cpu", iterations=1)
    recs = collect_records(again, records)
    assert recs["target_speed_no_prior_cpu"]["iterations"] == 1
    assert recs["target_speed_no_prior_cpu.earlier_2it"]["iterations"] == 2
    assert (records / "target_speed_no_prior_cpu.earlier_2it.json").is_file()


@pytest.mark.parametrize("doc, field", [
    ("[1, 2]", "JSON object"),
    ('{"format": 9}', "'format'"),
    ('{"format": 1, "run": "x", "source": "s", "config": {}, "iterations": "ten", "samples": 1, "evals": [], '
     '"first": {}, "last": {}}', "'iterations'"),
    ('{"format": 1, "run": "x", "source": "s", "config": {}, "iterations": 1, "samples": 1, "evals": [{}], '
     '"first": {}, "last": {}}', "evals[0]"),
    ('{"format": 1, "run": "x", "source": "s", "config": {}, "iterations": 1, "samples": 1, "evals": [], '
     '"first": {}, "last": {}, "curve": {"samples": [1], "episode_length": []}}', "'curve'"),
    ("{not json", "not a JSON run record"),
])
def test_bad_records_are_named(tmp_path, doc, field):
    bad = tmp_path / "records" / "broken_run.json"
    bad.parent.mkdir()
    bad.write_text(doc)
    with pytest.raises(DataError) as err:
        collect_records(tmp_path / "no_runs", bad.parent)
    assert "broken_run.json" in str(err.value) and field in str(err.value)


def test_make_results_names_a_bad_record_and_keeps_the_page(tmp_path, capsys):
    mr = _make_results()
    (tmp_path / "records").mkdir()
    (tmp_path / "records" / "x.json").write_text("{}")
    out = tmp_path / "results.md"
    out.write_text("the last good page")
    rc = mr.main(["--runs", str(tmp_path / "runs"), "--records", str(tmp_path / "records"), "--out", str(out)])
    assert rc == 2 and "x.json" in capsys.readouterr().err
    assert out.read_text() == "the last good page"


def test_records_read_back_from_a_generated_page_keep_its_numbers(evaluated_run, tmp_path):
    """The recovery of lost runs: a page made from records, read back, gives the same reported numbers."""
    mr = _make_results()
    rr = load_script("recover_run_records")
    runs, cfg, ev = evaluated_run
    recs = collect_records(runs, tmp_path / "records")
    page = mr.build_text(recs) + "\n" + mr.progress_section(recs, tmp_path)
    back = rr.recover(page, "a test page")["target_speed_no_prior_cpu"]
    assert back["source"] == "a test page" and back["config"]["seed"] == 3
    assert (back["iterations"], back["samples"]) == (2, 64)
    (e,) = back["evals"]
    assert e["iteration"] == 2 and e["trained"]["samples"] == 64
    assert e["normalized_task_return"] == pytest.approx(ev["normalized_task_return"], abs=5e-4)
    assert e["fall_rate"] == pytest.approx(ev["fall_rate"], abs=5e-3)
    rec = recs["target_speed_no_prior_cpu"]
    assert back["last"]["reward_task_mean"] == pytest.approx(rec["last"]["reward_task_mean"], rel=5e-3)
    path = tmp_path / "back.json"
    write_record(path, back)
    assert read_record(path)["evals"][0]["iteration"] == 2  # a valid record
