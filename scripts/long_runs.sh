#!/usr/bin/env bash
# The long CPU runs behind docs/results.md. Two chains run side by side (one core each);
# every step resumes from its last checkpoint, so rerunning after an interruption continues
# where it stopped. Logs go to each run folder. To stop a chain: kill -9 its bash first (else, once
# its trainer ends, it goes on to the next step), then kill -TERM the trainer. Not -INT: a job started
# in the background with nohup ignores SIGINT, so the trainer never sees it; TERM loses at most the
# iterations since the last checkpoint (checkpoint_every).
#   usage: nohup scripts/long_runs.sh speed &  nohup scripts/long_runs.sh walk &
#          nohup scripts/long_runs.sh speed_kl &     # target speed with an adaptive-KL actor rate
#          nohup scripts/long_runs.sh speed_task08_long &   # target speed at task 0.8 / prior 0.2 on from 6000
#                                       # iterations, evaluated every 3000 on the way to its config's 20000
#          nohup scripts/long_runs.sh speed_std005 &   # the same under the reference action std 0.05, 3660 iterations
#          nohup scripts/long_runs.sh speed_lr3e5 &   # the same with the actor rate 3e-5 (1e-4 clips half the ratios)
#          nohup scripts/long_runs.sh speed_lr1e5 &   # and with 1e-5
#          nohup scripts/long_runs.sh speed_seeds_lr3e5 &   # the 3e-5 run under seed 1 (3660 iterations)
#          nohup scripts/long_runs.sh speed_lr3e5_long &   # the 3e-5 run on past 3660, evaluated every 3000
#                                       # iterations from 6000 (where seed 0 at 1e-4 was) to its config's 36000
#          nohup scripts/long_runs.sh speed_anneal &   # a branch of that run at its 21000 checkpoint on at actor
#                                       # rate 1e-5 (init_from), evaluated every 1500 iterations to 27000
#          nohup scripts/long_runs.sh speed_envs256 &   # the same branch point on at 256 envs (4x the samples per
#                                       # update), evaluated every 375 iterations (the samples of 1500 at 64) to 22500
#          nohup scripts/long_runs.sh speed_envs256_scratch &   # target speed at 256 envs from the first
#                                       # iteration (the demo's prior), evaluated on 128 episodes every 375
#          nohup scripts/long_runs.sh speed_envs256_lr6e5 &   # the same branched at 200 with the actor at 6e-5
#          nohup scripts/long_runs.sh speed_envs512 &   # that run branched at 4140 on 512 envs (16384 samples an update)
#          nohup scripts/long_runs.sh speed_seeds_task08 &   # target speed at task 0.8 / prior 0.2 under seeds
#          nohup scripts/long_runs.sh speed_seeds_no_prior &  # 1 and 2, and its no-prior control (3660 iterations)
#          nohup scripts/long_runs.sh speed_baselines &   # (f): target speed without a prior, with AMP, then
#                                       # AMP-frozen on its discriminator, each capped at the SMP run's evaluated
#                                       # budget (2540 iterations)
#          nohup scripts/long_runs.sh run &      # run imitation, to the walk run's evaluated budget (1500 iterations)
#          nohup scripts/long_runs.sh crawl &    # crawl imitation (its own floor contacts), 1500 iterations
#          nohup scripts/long_runs.sh run_single &   # (g): the same with one random timestep per window
#          nohup scripts/long_runs.sh cartwheel &    # (c) cartwheel imitation (hand contacts), then (g) its
#                                       # single-timestep ablation, 1500 iterations each
#          nohup scripts/long_runs.sh backflip &     # the same for the backflip
#          nohup scripts/long_runs.sh spinkick &     # (c) spinkick imitation, 1500 iterations
#          nohup scripts/long_runs.sh spinkick_lr3e5 &   # the same with the actor rate 3e-5 (1e-4 clips most ratios)
#          nohup scripts/long_runs.sh backflip_world &   # the backflip in world axes (the reference's
#                                       # single-clip global_obs): its own world-frame clip prior, 1500 iterations
#          nohup scripts/long_runs.sh walk_baselines &   # AMP, then AMP-frozen on its discriminator,
#                                       # each capped at the SMP run's evaluated budget (1500 iterations)
#          nohup scripts/long_runs.sh steer &    # (b) steering with the held-out locomotion prior at 29k, CPU sizes
#          nohup scripts/long_runs.sh getup &    # (d) getup from fallen states, the same prior, 3000 iterations
#                                       # (evaluated at 1500 on the way: return 0.665, still rising)
#          nohup scripts/long_runs.sh location &   # (b) target location, the same prior, 1500 iterations
#          nohup scripts/long_runs.sh dodgeball &  # (b) dodgeball, the same prior, 1500 iterations
#          nohup scripts/long_runs.sh style_walk &   # (e) a walk in the 'old' style by CFG on the style prior,
#                                       # to the walk imitation's budget (2580 iterations), with its style accuracy
#          nohup scripts/long_runs.sh prior_long &   # the held-out locomotion prior bench part f judges
#          nohup scripts/long_runs.sh style_long &   # the style prior bench part e judges with --style-prior
#          scripts/long_runs.sh stand   # two 300-iteration balance checks (std 0.05 vs 0.02), minutes each
#          scripts/long_runs.sh eval    # evaluate the newest checkpoint of each policy run so far (once),
#                                       # then regenerate docs/results.md (safe while they train)
# Run folders live under runs/ (not in git) and go with the machine; docs/runs/<run>.json, the
# record make_results.py keeps of each, is what outlives them: commit it with docs/results.md.
# A run meant to go on in later sessions is saved with `python scripts/save_run.py runs/train/NAME`
# (resources/long_runs/NAME.tar.gz, committed) when it is stopped; train_run restores it.
set -u
cd "$(dirname "$0")/.."
py=.venv/bin/python
prior() {  # $1 = prior config name
    mkdir -p runs/priors/$1
    $py main.py prior train --config resources/priors/$1.toml --out runs/priors/$1 \
        --set progress_bar=false --set threads=1 >>runs/priors/$1/log.txt 2>&1
}
# A chain alone on the machine can give the PPO update the sim's idle threads: UPDATE_THREADS=2
# nohup scripts/long_runs.sh CHAIN & (the trainer's update_threads; 8-13% more samples/s on 2 cores,
# docs/benchmarks.md). Two chains side by side keep the default: each update would stall on the
# other's busy core.
UPDATE=update_threads=${UPDATE_THREADS:-0}
trained_to() {  # true when runs/train/$1 has a checkpoint at iteration $2 or later
    local last
    last=$(ls runs/train/$1/checkpoints 2>/dev/null | sed -n 's/^iter_0*\([0-9][0-9]*\)\.safetensors$/\1/p' | sort -n | tail -1)
    [ -n "$last" ] && [ "$last" -ge "$2" ]
}
train_run() {  # $1 = experiment name, then optional KEY=VALUE overrides for the trainer
    # a run saved in git (scripts/save_run.py) comes back first where this machine has none of it
    $py scripts/save_run.py --restore "$1" || return 1
    mkdir -p runs/train/$1
    # a rerun chain passes the steps it finished in an earlier session: skip them without starting the
    # trainer, which builds its envs and samples its GSI states (~24 s) before it finds nothing to do
    local want
    want=$(printf '%s\n' "${@:2}" | sed -n 's/^iterations=\([0-9][0-9]*\)$/\1/p' | tail -1)
    [ -n "$want" ] && trained_to "$1" "$want" && return 0
    $py main.py train --config resources/experiments/$1.toml $UPDATE "${@:2}" >>runs/train/$1/log.txt 2>&1
}
frozen_prior() {  # $1 = prior run, $2 = its step: an exported (EMA-only) copy at that step for a policy's reward, once
    local copy=runs/priors/$1_$(( $2 / 1000 ))k.safetensors step
    [ -f "$copy" ] && return 0
    $py main.py prior export runs/priors/$1 --out "$copy.new.safetensors" || return 1
    step=$($py -c "import json, sys; from safetensors import safe_open
print(json.loads(safe_open(sys.argv[1], 'pt').metadata()['header'])['step'])" "$copy.new.safetensors")
    # judged on the copy itself: prior_long may save a later step while this runs
    [ "$step" = "$2" ] || { rm -f "$copy.new.safetensors"
        echo "runs/priors/$1 is at step ${step:-?}, not $2; not exported" >&2; return 1; }
    mv "$copy.new.safetensors" "$copy"
}
evaluated() {  # true when the run's eval.json is of its newest checkpoint (a rerun chain need not evaluate it again)
    $py -c "import sys; from pathlib import Path; from core.jobs.run_dir import RunDir
run = RunDir(sys.argv[1]); ev, ckpt = run.latest_eval(), run.latest_checkpoint()
sys.exit(0 if ev and ckpt and Path(str(ev.get('checkpoint'))).resolve() == ckpt.resolve() else 1)" "$1"
}
EPISODES=${EVAL_EPISODES:-32}   # evaluation episodes (EVAL_EPISODES=128: a target-speed return's standard error 0.029, not 0.055)
policy() {  # train_run, then evaluate the newest checkpoint unless that is done
    train_run "$@" && { evaluated runs/train/$1 ||
        $py main.py eval runs/train/$1 --checkpoint latest --episodes $EPISODES >>runs/train/$1/log.txt 2>&1; }
}
seeded() {  # $1 = experiment, $2 = seed, then overrides: the experiment again under another seed, in
    # runs/train/$1_seed$2 (make_results.py sets its seeds side by side), evaluated like policy's runs
    local run=$1_seed$2
    mkdir -p runs/train/$run
    $py main.py train --config resources/experiments/$1.toml seed=$2 out=runs/train/$run $UPDATE "${@:3}" \
        >>runs/train/$run/log.txt 2>&1 && { evaluated runs/train/$run ||
        $py main.py eval runs/train/$run --checkpoint latest >>runs/train/$run/log.txt 2>&1; }
}
CLF=runs/classifiers/styles_bandai.safetensors   # judges the styled runs (runs/train/style_*)
classifier() {  # the Bandai style classifier, once
    [ -f $CLF ] || { mkdir -p "$(dirname $CLF)" &&
        $py main.py prior classifier --dataset resources/datasets/styles_bandai.toml --out $CLF \
            >>"$(dirname $CLF)/log.txt" 2>&1; }
}
styled_eval() {  # $1 = a styled run folder: its newest checkpoint with the style accuracy
    classifier && $py main.py eval "$1" --checkpoint latest --style-classifier $CLF >>"$1/log.txt" 2>&1
}
evaluate() {  # the newest checkpoint of every policy run that has one, unless it is evaluated already
    for run in runs/train/*/; do
        [ -d "$run/checkpoints" ] || continue
        evaluated "$run" && { echo "$run: its newest checkpoint is evaluated already"; continue; }
        case "$(basename "$run")" in
            style_*) styled_eval "$run" && echo "evaluated $run (with style accuracy)" ;;
            *) $py main.py eval "$run" --checkpoint latest >>"$run/log.txt" 2>&1 && echo "evaluated $run" ;;
        esac
    done
    $py scripts/make_results.py
}
case "${1:-}" in
    speed) prior walk_jog_run_cpu && policy target_speed_cpu ;;
    speed_kl) prior walk_jog_run_cpu && policy target_speed_kl_cpu ;;
    speed_task08) prior walk_jog_run_cpu && policy target_speed_task08_cpu iterations=3660 &&
        policy target_speed_task08_cpu iterations=6000 ;;
    speed_no_prior) policy target_speed_no_prior_cpu iterations=2540 &&   # the control beside speed_task08
        policy target_speed_no_prior_cpu iterations=3660 && policy target_speed_no_prior_cpu iterations=6000 ;;
    speed_task08_long) prior walk_jog_run_cpu && policy target_speed_task08_cpu iterations=9000 &&
        policy target_speed_task08_cpu iterations=12000 && policy target_speed_task08_cpu iterations=15000 &&
        policy target_speed_task08_cpu iterations=18000 && policy target_speed_task08_cpu ;;   # on to 20000
    speed_std005) prior walk_jog_run_cpu && policy target_speed_task08_std005_cpu iterations=3660 ;;
    speed_lr3e5) prior walk_jog_run_cpu && policy target_speed_task08_lr3e5_cpu iterations=3660 ;;
    speed_lr1e5) prior walk_jog_run_cpu && policy target_speed_task08_lr1e5_cpu iterations=3660 ;;
    speed_seeds_lr3e5) prior walk_jog_run_cpu && seeded target_speed_task08_lr3e5_cpu 1 iterations=3660 ;;   # beside its seed 0
    speed_lr3e5_long) prior walk_jog_run_cpu && for it in $(seq 6000 3000 36000); do   # to its config's 36000
        policy target_speed_task08_lr3e5_cpu iterations=$it || break; done ;;
    speed_anneal) prior walk_jog_run_cpu && for it in 22500 24000 25500 27000; do   # from the parent's 21000
        policy target_speed_task08_lr3e5_anneal_cpu iterations=$it || break; done ;;
    speed_envs256) prior walk_jog_run_cpu && for it in 21375 21750 22125 22500; do   # from the parent's 21000
        policy target_speed_task08_lr3e5_envs256_cpu iterations=$it || break; done ;;
    speed_envs256_scratch) for it in $(seq 375 375 12000); do   # 256 envs from the start, the demo's prior
        EPISODES=128 policy target_speed_task08_envs256_cpu iterations=$it || break; done ;;
    speed_envs256_lr6e5) for it in $(seq 375 375 12000); do   # that run branched at 200 with the actor at 6e-5
        EPISODES=128 policy target_speed_task08_envs256_lr6e5_cpu iterations=$it || break; done ;;
    speed_envs512) $py scripts/save_run.py --restore target_speed_task08_envs256_lr6e5_cpu &&   # its branch point
        for it in $(seq 4515 375 10140); do   # the 6e-5 run branched at 4140 on 512 envs
        EPISODES=128 policy target_speed_task08_envs512_cpu iterations=$it || break; done ;;
    speed_seeds_task08) prior walk_jog_run_cpu && seeded target_speed_task08_cpu 1 iterations=3660 &&
        seeded target_speed_task08_cpu 2 iterations=3660 ;;   # seeds 1 and 2 beside seed 0's 3660 evaluation
    speed_seeds_no_prior) seeded target_speed_no_prior_cpu 1 iterations=3660 &&
        seeded target_speed_no_prior_cpu 2 iterations=3660 ;;   # the control's seeds 1 and 2, the same budget
    walk) prior clip_walk_cpu && policy imitation_walk_cpu && prior locomotion_cpu ;;
    run) prior clip_run_cpu && policy imitation_run_cpu iterations=1500 ;;
    crawl) prior clip_crawl_cpu && policy imitation_crawl_cpu iterations=1500 ;;
    run_single) prior clip_run_cpu && policy imitation_run_single_cpu iterations=1500 ;;
    cartwheel) prior clip_cartwheel_cpu && policy imitation_cartwheel_cpu iterations=1500 &&
        policy imitation_cartwheel_single_cpu iterations=1500 ;;
    backflip_world) prior clip_backflip_world_cpu && policy imitation_backflip_world_cpu iterations=1500 ;;
    spinkick) prior clip_spinkick_cpu && policy imitation_spinkick_cpu iterations=1500 ;;
    spinkick_lr3e5) prior clip_spinkick_cpu && policy imitation_spinkick_lr3e5_cpu iterations=1500 ;;
    backflip) prior clip_backflip_cpu && policy imitation_backflip_cpu iterations=1500 &&
        policy imitation_backflip_single_cpu iterations=1500 ;;
    speed_baselines) policy target_speed_no_prior_cpu iterations=2540 &&
        policy target_speed_amp_cpu iterations=2540 &&
        policy target_speed_amp_frozen_cpu iterations=2540 ;;
    walk_baselines) policy imitation_walk_amp_cpu iterations=1500 &&
        policy imitation_walk_amp_frozen_cpu iterations=1500 ;;
    steer) frozen_prior locomotion_holdout_cpu 29000 && policy steering_cpu ;;
    getup) frozen_prior locomotion_holdout_cpu 29000 && policy getup_cpu iterations=6000 ;;
    location) frozen_prior locomotion_holdout_cpu 29000 && policy location_cpu iterations=1500 ;;
    location_task08) frozen_prior locomotion_holdout_cpu 29000 && policy location_task08_cpu iterations=1500 ;;
    dodgeball) frozen_prior locomotion_holdout_cpu 29000 && policy dodgeball_cpu iterations=1500 ;;
    style_walk) prior styles_bandai_cpu && train_run style_old_walk_cpu iterations=2580 &&
        styled_eval runs/train/style_old_walk_cpu ;;
    prior_long) prior locomotion_holdout_cpu ;;
    style_long) prior styles_bandai_cpu ;;
    stand) policy stand_still_std005_cpu && policy stand_still_cpu ;;
    eval) evaluate ;;
    *) echo "usage: $0 speed|speed_kl|speed_task08|speed_task08_long|speed_std005|speed_lr3e5|speed_lr1e5|speed_seeds_lr3e5|speed_lr3e5_long|speed_no_prior|speed_seeds_task08|speed_seeds_no_prior|speed_baselines|walk|run|crawl|run_single|cartwheel|backflip|backflip_world|spinkick|spinkick_lr3e5|walk_baselines|steer|getup|location|location_task08|dodgeball|style_walk|prior_long|style_long|stand|eval" >&2; exit 2 ;;
esac
