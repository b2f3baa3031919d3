"""docs/results.md is generated from run folders: evaluated runs show their numbers, absent ones say so."""
from pathlib import Path

from core.rl.config import TrainerConfig, load_trainer_config
from core.rl.evaluate import evaluate
from core.rl.trainer import train
from script_helpers import load_script

ROOT = Path(__file__).resolve().parent.parent


def _make_results():
    return load_script("make_results")


def test_baseline_table_reads_runs_and_never_invents_numbers(tmp_path):
    mr = _make_results()
    runs = tmp_path / "runs"
    # A real (tiny) no-prior run, evaluated, and an AMP run folder that was trained but not evaluated.
    cfg = TrainerConfig(out=str(runs / "target_speed_no_prior_cpu"), task="target_speed", reward="none", num_envs=4,
                        rollout_steps=8, iterations=1, threads=1, seed=5, episode_seconds=2.0,
                        ppo=dict(actor_hidden=[16], critic_hidden=[16]))
    train(cfg)
    ev = evaluate(cfg.out, episodes=4)  # 2 s episodes: each ends, by a fall or by time
    assert ev["reward"] == "none"
    train(TrainerConfig(**{**cfg.to_dict(), "out": str(runs / "target_speed_amp_cpu")}))
    recs = tmp_path / "records"
    text = mr.build_text(mr.collect_records(runs, recs)[0])
    table = text.split("## SMP beside AMP")[1]
    speed = next(line for line in table.splitlines() if line.startswith("| Target speed"))
    smp, amp, frozen, none = [c.strip() for c in speed.strip("|").split("|")[1:]]
    assert smp == "not run / 0.918" and frozen == "not run / 0.158"
    assert amp == "not evaluated (1 it) / 0.904"
    assert none == f"{ev['normalized_task_return']:.3f} (1 it) / 0.905"
    walk = next(line for line in table.splitlines() if line.startswith("| Walk imitation"))
    assert walk.count("not run") == 3 and walk.rstrip(" |").endswith("n/a")
    # The detailed table gives the seed and iterations of the evaluated run.
    row = next(line for line in text.splitlines() if "`target_speed_no_prior_cpu`" in line and "| 1 |" in line)
    assert row.rstrip(" |").endswith("5")
    # A run that trains on after its evaluation is reported at the evaluated checkpoint.
    train(TrainerConfig(**{**cfg.to_dict(), "iterations": 2}))
    again = mr.build_text(mr.collect_records(runs, recs)[0])
    row = next(line for line in again.splitlines() if "`target_speed_no_prior_cpu`" in line)
    assert "| 1 | 32 |" in row, row  # iteration 1, 4 envs x 8 steps
    # Evaluated again at iteration 2: the table moves on, the history keeps both.
    ev2 = evaluate(cfg.out, episodes=4, checkpoint="latest")
    row = next(line for line in mr.build_text(mr.collect_records(runs, recs)[0]).splitlines()
               if "`target_speed_no_prior_cpu`" in line)
    assert "| 2 | 64 |" in row, row
    hist = mr.eval_history_section(mr.collect_records(runs, recs)[0])
    row = next(line for line in hist.splitlines() if "`target_speed_no_prior_cpu`" in line)
    assert (f"1: {ev['normalized_task_return']:.3f} on 4 episodes, {ev['fall_rate']:.0%}; "
            f"2: {ev2['normalized_task_return']:.3f} on 4 episodes") in row  # not the usual 32: said
    assert "target_speed_amp_cpu" not in hist  # never evaluated: no row


def test_baseline_runs_share_the_smp_runs_settings():
    """Each comparison is only fair if the baseline trains like the SMP run beside it."""
    mr = _make_results()
    root = ROOT / "resources" / "experiments"
    for _, _, methods in mr.BASELINES:
        smp = load_trainer_config(root / f"{methods[0][1]}.toml")
        for label, name, _ in methods[1:]:
            if name is None:
                continue
            c = load_trainer_config(root / f"{name}.toml")
            assert c.out == f"runs/train/{name}"
            for k in ("task", "task_config", "num_envs", "rollout_steps", "iterations", "ppo"):
                assert getattr(c, k) == getattr(smp, k), (name, k)
            # Both start from natural motion: SMP from its prior (GSI, dataset-free), the baselines
            # from the clips they read anyway (RSI); otherwise the same rule.
            assert c.state_init == smp.state_init or (smp.state_init, c.state_init) == ("gsi", "reference"), name


def test_noise_check_reads_the_stand_still_runs(tmp_path):
    mr = _make_results()
    runs = tmp_path / "runs"
    cfg = load_trainer_config(ROOT / "resources/experiments/stand_still_cpu.toml",
                              [f"out={runs / 'stand_still_cpu'}", "iterations=1", "num_envs=4", "rollout_steps=8",
                               "episode_seconds=2.0", "ppo.actor_hidden=[16]", "ppo.critic_hidden=[16]"])
    train(cfg)
    ev = evaluate(cfg.out, episodes=2)
    text = mr.noise_check_section(mr.collect_records(runs, tmp_path / "records")[0])
    row = next(line for line in text.splitlines() if "`stand_still_cpu`" in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == str(cfg.ppo.action_std) and cells[2] == "1"
    assert cells[4] == f"{ev['normalized_task_return']:.3f}" and cells[5] == f"{ev['episode_length']:.0f}"
    missing = next(line for line in text.splitlines() if "`stand_still_std005_cpu`" in line)
    assert "not run yet" in missing


def test_history_counts_an_unchanged_evaluation_once():
    """The long-run chain may evaluate a finished run's checkpoint again: the same numbers show once, counted."""
    mr = _make_results()
    e = {"iteration": 1500, "dtw_position_error": 0.2236, "fall_rate": 0.8125}
    later = {**e, "iteration": 1600, "dtw_position_error": 0.2}
    recs = {"imitation_backflip_cpu": {"evals": [e, dict(e), later, dict(e)]}}
    row = next(line for line in mr.eval_history_section(recs).splitlines() if "imitation_backflip_cpu" in line)
    assert row.endswith("| 1500: 0.224 m, 81% (x2); 1600: 0.200 m, 81%; 1500: 0.224 m, 81% |"), row


def test_seeds_sit_side_by_side_at_the_budget_most_reached():
    """A run and its NAME_seedS reruns: compared at the iteration the most seeds were evaluated at; a
    seed not evaluated there says why and stays out of the mean, and one still training does not pull
    the comparison to the single run evaluated furthest."""
    mr = _make_results()

    def rec(seed, *evals, iterations=3660, target=3660):
        return {"config": {"seed": seed, "iterations": target}, "iterations": iterations,
                "evals": [{"iteration": i, "normalized_task_return": v, "fall_rate": 0.5} for i, v in evals]}

    recs = {"target_speed_task08_cpu": rec(0, (3660, 0.2), (6000, 0.3), iterations=6000, target=6000),
            "target_speed_task08_cpu_seed1": rec(1, (2540, 0.05), (3660, 0.1)),
            "target_speed_task08_cpu_seed2": rec(2, (3660, 0.15)),
            "target_speed_task08_cpu_seed3": rec(3, iterations=500),
            "target_speed_no_prior_cpu": rec(0, (3660, 0.02), (6000, 0.07), iterations=6000, target=6000),
            "target_speed_no_prior_cpu_seed1": rec(1, iterations=1200),
            "target_speed_no_prior_cpu_seed2": rec(2, (2540, 0.01), iterations=2540, target=2540),
            "imitation_walk_cpu": rec(0, (1500, 0.03))}
    assert mr.seed_groups(recs) == {
        "target_speed_no_prior_cpu": ["target_speed_no_prior_cpu", "target_speed_no_prior_cpu_seed1",
                                      "target_speed_no_prior_cpu_seed2"],
        "target_speed_task08_cpu": ["target_speed_task08_cpu", "target_speed_task08_cpu_seed1",
                                    "target_speed_task08_cpu_seed2", "target_speed_task08_cpu_seed3"]}
    lines = mr.seeds_section(recs).splitlines()
    smp = next(line for line in lines if "`target_speed_task08_cpu`" in line)
    assert ("| 3660 | seed 0: 0.200, 50% falls; seed 1: 0.100, 50% falls; seed 2: 0.150, 50% falls; "
            "seed 3: not evaluated at 3660 (500 it trained so far) | 3 |") in smp, smp
    assert smp.endswith("| 0.150 (0.100 to 0.200) |"), smp
    none = next(line for line in lines if "`target_speed_no_prior_cpu`" in line)  # 6000 and 3660 tie: the later
    assert ("| 6000 | seed 0: 0.070, 50% falls; seed 1: not evaluated at 6000 (trains to 3660 only); "
            "seed 2: not evaluated at 6000 (trains to 2540 only) | 1 | — |") in none, none
    assert mr.seeds_section({"imitation_walk_cpu": recs["imitation_walk_cpu"]}) == ""
    # with the episodes' spread (ddof 0), each seed's value carries its standard error: 0.08 / sqrt(15)
    recs["target_speed_task08_cpu_seed2"]["evals"][0] |= {"normalized_task_return_std": 0.08, "episodes": 16}
    smp = next(line for line in mr.seeds_section(recs).splitlines() if "`target_speed_task08_cpu`" in line)
    assert "seed 2: 0.150 ± 0.021, 50% falls;" in smp, smp


def test_speed_tracking_shows_each_run_by_goal_speed_one_table_per_range():
    """The speed reached by goal speed, from evaluations' tracking reports: target speed and steering
    bin different ranges, so each gets its own table; a run without the report has no row."""
    import numpy as np

    from core.eval.speed_tracking import SpeedTracking

    def report(lo, hi, speed):
        t = SpeedTracking((lo, hi), num_bins=2)
        t.add(np.array([lo, hi]), np.array([speed, speed + 0.5]), np.array([0.8, 0.1]), np.array([True, True]))
        return t.report()

    mr = _make_results()
    recs = {"target_speed_a": {"evals": [{"iteration": 100, "fall_within_1s_rate": 0.25, **report(1.2, 6.8, 1.0)}]},
            "steering_b": {"evals": [{"iteration": 50, **report(0.5, 5.0, 2.0)}]},
            "imitation_walk_cpu": {"evals": [{"iteration": 10, "dtw_position_error": 0.1}]}}
    text = mr.speed_tracking_section(recs)
    assert "| run | iteration | goal 1.2-4 m/s | goal 4-6.8 m/s | fell within 1 s |" in text
    assert "| run | iteration | goal 0.5-2.75 m/s | goal 2.75-5 m/s | fell within 1 s |" in text
    assert "| `target_speed_a` | 100 | 1.00 ± 0.00, r 0.80 | 1.50 ± 0.00, r 0.10 | 25% |" in text
    assert "| `steering_b` | 50 | 2.00 ± 0.00, r 0.80 | 2.50 ± 0.00, r 0.10 |  |" in text
    assert "imitation_walk_cpu" not in text
    assert mr.speed_tracking_section({"imitation_walk_cpu": recs["imitation_walk_cpu"]}) == ""


def test_lr_sweep_reads_each_run_at_the_iteration_compared():
    """The actor-rate sweep sets a run and its lower-rate variants side by side at the iteration most
    of them were evaluated at, each PPO number read off the run's own curve there (not its last point);
    a run short of that iteration says how far it got, and a record without KL shows a dash."""
    mr = _make_results()

    def rec(lr, seed, iterations, evals, kl=True):
        samples = [i * 2048 for i in (1000, 2000, 3000)]
        curve = {"samples": samples, "episode_length": [10.0, 20.0, 30.0], "reward_task_mean": [0.1, 0.2, 0.3],
                 "reward_prior_mean": [0.01, 0.02, 0.03]}
        if kl:
            curve |= {"kl": [lr * 1e4, lr * 2e4, lr * 3e4], "clip_frac": [0.1, 0.2, 0.3]}
        return {"config": {"seed": seed, "ppo": {"actor_lr": lr}}, "iterations": iterations,
                "samples": iterations * 2048, "curve": curve,
                "evals": [{"iteration": i, "normalized_task_return": v, "fall_rate": 0.25} for i, v in evals]}

    recs = {"target_speed_task08_cpu": rec(1e-4, 0, 3000, [(2000, 0.2), (3000, 0.3)], kl=False),
            "target_speed_task08_cpu_seed1": rec(1e-4, 1, 2000, [(2000, 0.1)]),
            "target_speed_task08_lr3e5_cpu": rec(3e-5, 0, 2500, [(2000, 0.4)]),
            "target_speed_task08_lr1e5_cpu": rec(1e-5, 0, 1500, [])}
    text = mr.lr_sweep_section(recs)
    assert "`target_speed_task08_cpu` and its variants at iteration 2000:" in text, text
    row = {line.split("|")[1].strip(): line for line in text.splitlines() if line.startswith("| `")}
    assert row["`target_speed_task08_cpu`"] == "| `target_speed_task08_cpu` | 0.0001 | 0 | — | — | 20.0 | 0.020 | 0.200 | 25% |"
    assert row["`target_speed_task08_lr3e5_cpu`"] == \
        "| `target_speed_task08_lr3e5_cpu` | 3e-05 | 0 | 0.600 | 20% | 20.0 | 0.020 | 0.400 | 25% |"
    assert row["`target_speed_task08_lr1e5_cpu`"].endswith("| — | — | — | — | (1500 it trained) | — |")
    assert mr.lr_sweep_section({"imitation_spinkick_cpu": recs["target_speed_task08_cpu"]}) == ""
