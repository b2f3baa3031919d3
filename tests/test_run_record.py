"""Run records: what docs/results.md says about a run outlives the run folder it was made from."""
import json
import re
import shutil
from pathlib import Path

import pytest

from core.errors import DataError
from core.jobs.run_dir import RunDir
from core.jobs.run_record import FROM_FOLDER, collect_records, read_record, record_from_run, write_record
from core.rl.config import TrainerConfig
from core.rl.evaluate import evaluate
from core.rl.trainer import train
from script_helpers import ROOT, load_script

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
    before = mr.build_text(collect_records(mine, records)[0])
    row = next(line for line in before.splitlines() if "`target_speed_no_prior_cpu`" in line and "| 2 |" in line)
    shutil.rmtree(mine / "target_speed_no_prior_cpu")
    recs, fresh = collect_records(mine, records)
    assert not fresh and mr.build_text(recs) == before  # the same row, from the record
    assert row in before
    section = mr.records_section(recs, fresh, tmp_path)
    assert "| run folder | `target_speed_no_prior_cpu` |" in section


def test_a_run_started_again_keeps_the_earlier_record_and_a_resumed_one_refreshes_it(evaluated_run, tmp_path):
    runs, cfg, _ = evaluated_run
    mine = tmp_path / "runs"
    shutil.copytree(runs, mine)
    records = tmp_path / "records"
    collect_records(mine, records)
    # A resume: the trainer drops the rows after its last checkpoint and trains on from there.
    RunDir(mine / "target_speed_no_prior_cpu").truncate_metrics(1)
    recs, fresh = collect_records(mine, records)
    assert recs["target_speed_no_prior_cpu"]["iterations"] == 1 and fresh == {"target_speed_no_prior_cpu"}
    assert sorted(p.name for p in records.iterdir()) == ["target_speed_no_prior_cpu.json"]
    # Started again from scratch under the same name, twice: each earlier record is kept.
    for n in (1, 2):
        collect_records(runs, records)  # the 2-iteration run again
        shutil.rmtree(mine / "target_speed_no_prior_cpu")
        _tiny_run(mine / "target_speed_no_prior_cpu", iterations=1)
        recs, fresh = collect_records(mine, records)
    assert recs["target_speed_no_prior_cpu"]["iterations"] == 1
    assert {n for n in recs if ".earlier_" in n} == {"target_speed_no_prior_cpu.earlier_2it",
                                                   "target_speed_no_prior_cpu.earlier_2it_2",
                                                   "target_speed_no_prior_cpu.earlier_1it"}
    section = _make_results().records_section(recs, fresh, tmp_path)
    assert "Earlier runs under a name" in section and "`target_speed_no_prior_cpu.earlier_2it_2`" in section


def test_cpu_hours_count_to_the_evaluated_iteration_and_long_curves_are_thinned(tmp_path):
    run = RunDir(tmp_path / "runs" / "long")
    run.write_spec({"config": {"threads": 2, "seed": 7}})
    for i in range(1, 1001):
        run.append_metrics({"iteration": i, "samples": 100 * i, "time_rollout": 1.0, "time_reward": 0.5,
                            "time_update": 0.3, "episode_length": float(i), "reward_task_mean": 0.5,
                            "reward_prior_mean": None})
    run.write_eval({"iteration": 400, "normalized_task_return": 0.25, "per_env": [1, 2]})
    rec = record_from_run(run)
    (e,) = rec["evals"]
    assert e["trained"] == {"iterations": 400, "samples": 40000, "cpu_hours": pytest.approx(400 * 1.8 * 2 / 3600)}
    assert rec["cpu_hours"] == pytest.approx(1000 * 1.8 * 2 / 3600) and "per_env" not in e
    c = rec["curve"]
    assert len(c["samples"]) == 200 and c["samples"][0] == 2000 and c["samples"][-1] == 100000
    assert c["samples"] == sorted(set(c["samples"]))
    assert c["episode_length"][-1] == pytest.approx(sum(range(981, 1001)) / 20)  # a 20-iteration mean
    assert set(c["reward_prior_mean"]) == {None}
    assert rec["first"]["episode_length"] == pytest.approx(10.5) and rec["last"]["reward_prior_mean"] is None
    write_record(tmp_path / "long.json", rec)
    assert read_record(tmp_path / "long.json") == rec


_GOOD = ('{"format": 1, "run": "x", "source": "s", "config": {}, "iterations": 1, "samples": 1, "evals": [], '
         '"first": {}, "last": {}}')


@pytest.mark.parametrize("doc, field", [
    ("[1, 2]", "JSON object"),
    ('{"format": 9}', "'format'"),
    ('{"format": 1, "run": "x", "source": "s", "config": {}, "iterations": "ten", "samples": 1, "evals": [], '
     '"first": {}, "last": {}}', "'iterations'"),
    ('{"format": 1, "run": "x", "source": "s", "config": {}, "iterations": 1, "samples": 1, "evals": [{}], '
     '"first": {}, "last": {}}', "evals[0]"),
    ('{"format": 1, "run": "x", "source": "s", "config": {}, "iterations": 1, "samples": 1, "evals": [], '
     '"first": {}, "last": {}, "curve": {"samples": [1], "episode_length": []}}', "curve.episode_length"),
    ("{not json", "not a JSON run record"),
    (_GOOD.replace('"evals": []', '"evals": [{"iteration": 1, "trained": {"samples": 1}}]'), "evals[0].trained.iterations"),
    (_GOOD.replace('"evals": []', '"evals": [{"iteration": 1, "x": [1], "trained": {"iterations": 1, "samples": 1}}]'),
     "evals[0].x"),
    (_GOOD.replace('"first": {}', '"first": {"episode_length": "long"}'), "first.episode_length"),
    (_GOOD.replace('"evals": []', '"evals": [{"iteration": 1, "fall_rate": "9%", "trained": {"iterations": 1, '
                   '"samples": 1}}]'), "evals[0].fall_rate"),
    (_GOOD.replace('"config": {}', '"config": {"ppo": 3}'), "config.ppo"),
    (_GOOD.replace('"last": {}', '"last": {}, "curve": {"samples": [1], "episode_length": ["a"], '
                   '"reward_task_mean": [1], "reward_prior_mean": [1]}'), "curve.episode_length"),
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
    recs, _ = collect_records(runs, tmp_path / "records")
    page = mr.build_text(recs) + "\n" + mr.progress_section(recs, tmp_path, draw=False)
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


def test_results_page_is_what_the_records_make():
    """docs/results.md is generated: rebuilt from the committed records alone, it reads the same
    (but for its date and the list of which runs came from records, which depends on the folders
    the page was generated beside)."""
    mr = _make_results()
    docs = ROOT / "docs"
    recs, _ = collect_records(ROOT / "no run folders here", docs / "runs")  # reads; writes nothing
    built = mr.build_page(recs, docs, draw=False)

    def body(text: str) -> str:
        return re.sub(r"make_results.py` on \d{4}-\d{2}-\d{2}", "", text.split("\n## Runs from their records")[0])

    assert body((docs / "results.md").read_text()) == body(built), "run: python scripts/make_results.py"
