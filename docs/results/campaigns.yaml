# Every results campaign: what ran, where its run dirs are, and what it found.
# `python -m gem_mjx.host.results_index` writes docs/results.md from this file, and with
# `--reports` regenerates each campaign's report.md with `gem-mjx report` from its run dirs.
# Fields: dir (under docs/results/), group, title, card, date, settings (which defaults the
# runs used), train (the command of each run; ALGO: each algorithm of the campaign), runs
# (the run dirs the report reads), reference (published curves, under docs/results/reference/),
# at (report at this env step), also (run dirs only an extra figure reads), stored (false: the
# run dirs were not kept, the report is the one generated at the time), finding.
settings:
  earlier: >-
    gem-mjx's defaults before 2026-12-25 (TD-MPC2's discount heuristic, 0.995 on
    HumanoidBench; lambda per action dimension; no bootstrap through falls)
  source: >-
    each variant on the settings of the code its published figures came from
    (docs/algorithms.md): gem and PO-MPC the JAX PO-MPC stack's, bmpc bmpc-jax's, tdmpc2
    HumanoidBench's TD-MPC2
  before-fixes: code before the stability fixes of 2026-12-15 (KL weighting, log-std range, pretraining)

groups:
  - HumanoidBench h1hand, 5M model
  - cartpole-swingup, 5M model
  - Tiny model on a 2-core CPU
  - Before the stability fixes of 2026-12-15

campaigns:
  - dir: h1hand-stand-both-source-settings-2026-12-25
    group: HumanoidBench h1hand, 5M model
    title: "`h1hand-stand`: GEM-MPC and BMPC each on its source stack's settings, at 75.4k"
    card: NVIDIA H200 (bmpc on earlier settings H100)
    date: 2026-12-25
    settings: gem (kl_coef=0.16 kl_reduction=sum discount=0.99) and bmpc (discount=0.99 consistency_coef=10 no entropy, bootstrap through falls) on source; the third run bmpc on earlier
    train: gem-mjx train algo=ALGO task=h1hand-stand seeds=3 steps=100000 eval_every=25000 save_replay=false checkpoint_every=0 (bmpc on source stopped at 77.4k by a time limit)
    runs:
      - h1hand-stand-gem-source-settings-h200-2026-12-25-3-seeds-100k
      - h1hand-stand-bmpc-source-settings-h200-2026-12-25-3-seeds-77k
      - h1hand-stand-bmpc-h100-2026-12-23-3-seeds-100k
    reference: published_h1hand_returns.json
    at: 75392
    finding: >-
      At 75.4k GEM-MPC scores 133.4 [99.9, 157.8] and BMPC on bmpc-jax's settings 102.2 [72.6,
      138.6]: P(gem > bmpc) = 0.89 [0.56, 1.00]. GEM-MPC is ahead at every evaluation (38.3
      against 33.9 at 25.8k, 84.8 against 61.8 at 50.6k). bmpc-jax's settings did not help
      BMPC (113.3 at 75.4k on the earlier ones, P = 0.33). Over 55.6k-77.9k BMPC's Q at the
      replay's actions is 9.8 against GEM-MPC's Q_bc of 26.2.

  - dir: h1hand-stand-source-settings-2026-12-25
    group: HumanoidBench h1hand, 5M model
    title: "`h1hand-stand`: GEM-MPC on the JAX PO-MPC stack's settings, beside BMPC, GEM-MPC on the earlier settings, PO-MPC with lazy reanalyze and TD-MPC2"
    card: NVIDIA H200 (gem on earlier settings, bmpc and tdmpc2 H100)
    date: 2026-12-25
    settings: gem kl_coef=0.16 kl_reduction=sum discount=0.99 on source; the others on earlier
    train: gem-mjx train algo=ALGO task=h1hand-stand seeds=3 steps=100000 eval_every=25000 save_replay=false checkpoint_every=0
    runs:
      - h1hand-stand-gem-source-settings-h200-2026-12-25-3-seeds-100k
      - h1hand-stand-bmpc-h100-2026-12-23-3-seeds-100k
      - h1hand-stand-gem-h100-2026-12-22-3-seeds-100k
      - h1hand-stand-pompc_lr-h200-2026-12-23-3-seeds-100k
      - h1hand-stand-tdmpc2-h100-2026-12-22-3-seeds-100k
    reference: published_h1hand_returns.json
    finding: >-
      On the source settings GEM-MPC reaches 170.9 [154.7, 188.5] against BMPC's 182.0
      [85.1, 304.4]: P(gem > bmpc) = 0.56 [0.00, 1.00], unresolved at 3 seeds (148.6 on the
      earlier settings). It leads BMPC at 50.6k (84.8 against 52.5) and 75.4k (133.4 against
      113.3), its seeds spread a fifth as far, and it is far ahead of PO-MPC with lazy reanalyze
      and TD-MPC2 (P = 1.00). Q_s stays below the discount's ceiling of 100 (26.6 at the
      replay's actions in the last quarter, Q_bc 32.8; 167 on the earlier settings). BMPC here
      still ran the earlier settings.

  - dir: h1hand-walk-source-settings-2026-12-25
    group: HumanoidBench h1hand, 5M model
    title: "`h1hand-walk`: GEM-MPC on the JAX PO-MPC stack's settings, beside BMPC, GEM-MPC on the earlier settings and TD-MPC2"
    card: NVIDIA H200 (tdmpc2 H100)
    date: 2026-12-25
    settings: gem kl_coef=0.16 kl_reduction=sum discount=0.99 on source; the others on earlier
    train: gem-mjx train algo=ALGO task=h1hand-walk seeds=3 steps=100000 eval_every=25000 save_replay=false checkpoint_every=0
    runs:
      - h1hand-walk-gem-source-settings-h200-2026-12-25-3-seeds-100k
      - h1hand-walk-bmpc-h200-2026-12-25-3-seeds-100k
      - h1hand-walk-gem-h200-2026-12-23-3-seeds-100k
      - h1hand-walk-tdmpc2-h100-2026-12-23-3-seeds-100k
    reference: published_h1hand_returns.json
    finding: >-
      On the source settings GEM-MPC reaches 55.0 [37.9, 82.1] against BMPC's 56.4 [39.5,
      69.1]: level, P(gem > bmpc) = 0.44 [0.00, 1.00] (41.9 on the earlier settings). Q_s no
      longer climbs to the discount's ceiling (-0.5 to -6 at the replay's actions, against
      110), and pi_reg's gate passes 23% of targets (2% before). BMPC here still ran the
      earlier settings.

  - dir: h1hand-stand-h100-100k
    group: HumanoidBench h1hand, 5M model
    title: "`h1hand-stand`: GEM-MPC against BMPC, TD-MPC2, PO-MPC with lazy reanalyze, and GEM-MPC with lambda = 10"
    card: NVIDIA H100 (lambda = 10 and pompc_lr H200)
    date: 2026-12-22 and 23
    settings: earlier
    train: gem-mjx train algo=ALGO task=h1hand-stand seeds=3 steps=100000 eval_every=25000 save_replay=false checkpoint_every=0 (lambda = 10 with kl_coef=10)
    runs:
      - h1hand-stand-gem-h100-2026-12-22-3-seeds-100k
      - h1hand-stand-tdmpc2-h100-2026-12-22-3-seeds-100k
      - h1hand-stand-bmpc-h100-2026-12-23-3-seeds-100k
      - h1hand-stand-gem-kl10-h200-2026-12-23-3-seeds-100k
      - h1hand-stand-pompc_lr-h200-2026-12-23-3-seeds-100k
    also:
      - h1hand-stand-pompc_lr-h100-2026-12-23-3-seeds-76k
    reference: published_h1hand_returns.json
    finding: >-
      GEM-MPC 148.6 [112.5, 219.9] against BMPC's 182.0 [85.1, 304.4] (P = 0.44 [0.00,
      1.00]: unresolved at 3 seeds), far ahead of TD-MPC2 (33.9) and PO-MPC with lazy
      reanalyze (35.1; P = 1.00). lambda = 10 ends level (143.7) but leads at 50.6k (114.8
      against 54.6 and BMPC's 52.5). With lambda = 1, Q_s overestimates (164 at the replay's
      actions against Q_bc's 23). PO-MPC's flat curve repeats on an H100 (the -76k dir:
      27.8 / 38.0 / 34.0 at 25.8k / 50.6k / 75.4k against 24.7 / 40.0 / 40.1).

  - dir: h1hand-walk-h100-2026-12-23-100k
    group: HumanoidBench h1hand, 5M model
    title: "`h1hand-walk`: GEM-MPC against TD-MPC2"
    card: NVIDIA H200 (gem), H100 (tdmpc2)
    date: 2026-12-23
    settings: earlier
    train: gem-mjx train algo=ALGO task=h1hand-walk seeds=3 steps=100000 eval_every=25000 save_replay=false checkpoint_every=0
    runs:
      - h1hand-walk-tdmpc2-h100-2026-12-23-3-seeds-100k
      - h1hand-walk-gem-h200-2026-12-23-3-seeds-100k
    reference: published_h1hand_returns.json
    finding: >-
      GEM-MPC 41.9 [34.2, 49.5], still rising, every seed above every TD-MPC2 seed at every
      evaluation; our TD-MPC2 8.9 [8.0, 9.4] sits well below its published 22 (BMPC 30).

  - dir: h1hand-100k-both-tasks
    group: HumanoidBench h1hand, 5M model
    title: "Both h1hand tasks aggregated: GEM-MPC against TD-MPC2 (and BMPC on stand)"
    card: NVIDIA H100 and H200
    date: 2026-12-22 and 23
    settings: earlier
    train: the commands of the two campaigns above
    runs:
      - h1hand-stand-gem-h100-2026-12-22-3-seeds-100k
      - h1hand-walk-gem-h200-2026-12-23-3-seeds-100k
      - h1hand-stand-tdmpc2-h100-2026-12-22-3-seeds-100k
      - h1hand-walk-tdmpc2-h100-2026-12-23-3-seeds-100k
      - h1hand-stand-bmpc-h100-2026-12-23-3-seeds-100k
    reference: published_h1hand_returns.json
    finding: >-
      Aggregate IQM GEM-MPC 79.4 [73.8, 130.8] against TD-MPC2's 20.8 [20.2, 23.2];
      P(gem > tdmpc2) = 1.00 [1.00, 1.00] over both tasks.

  - dir: h1hand-stand-h100-2026-12-22
    group: HumanoidBench h1hand, 5M model
    title: "`h1hand-stand`: GEM-MPC to 40.7k"
    card: NVIDIA H100
    date: 2026-12-22
    settings: earlier
    train: gem-mjx train algo=gem task=h1hand-stand seeds=3 steps=40000 eval_every=20000 save_replay=false checkpoint_every=0
    runs:
      - h1hand-stand-gem-h100-2026-12-22-3-seeds-40k
    reference: published_h1hand_returns.json
    finding: >-
      39.4 at 20.8k and 38.0 [29.8, 45.1] at 40.7k, in line with the 100k run's 41.1 at
      25.8k and 54.6 at 50.6k.

  - dir: h1hand-stand-h200-2026-12-19
    group: HumanoidBench h1hand, 5M model
    title: "`h1hand-stand`: GEM-MPC after the stability fixes, 1 seed (stability.png: before and after)"
    card: NVIDIA H200
    date: 2026-12-19
    settings: earlier
    train: gem-mjx train algo=gem task=h1hand-stand seeds=1 steps=100000 eval_every=25000 save_replay=false checkpoint_every=0 (stopped at 91.3k)
    runs:
      - h1hand-stand-gem-h200-2026-12-19
    also:
      - h1hand-stand-gem-h200-before
    reference: published_h1hand_returns.json
    finding: >-
      No divergence to 91.3k where the same job before the fixes diverged at 41k; 68 at
      50.6k and 69 at 75.4k. stability.png is `python benchmarks/stability_plot.py` over
      the two runs' metrics.

  - dir: h1hand-stand-diagnostics-h200
    group: HumanoidBench h1hand, 5M model
    title: "`h1hand-stand`: the gem job beside our TD-MPC2 (training diagnostics), 1 seed each"
    card: NVIDIA H200
    date: 2026-12-15 and 19
    settings: earlier
    train: gem-mjx train algo=ALGO task=h1hand-stand seeds=1 steps=100000 eval_every=25000 save_replay=false checkpoint_every=0
    runs:
      - h1hand-stand-gem-h200-2026-12-19
      - h1hand-stand-tdmpc2-h200-before
    finding: >-
      TD-MPC2's policy prior sits at its log-std bound (2.0) in every dimension from its
      first updates; its Q is higher than gem's Q_s at lower returns.

  - dir: cartpole-swingup-h100-100k
    group: cartpole-swingup, 5M model
    title: "`cartpole-swingup`: GEM-MPC against TD-MPC2 to 100.2k"
    card: NVIDIA H100 (gem), H200 (tdmpc2)
    date: 2026-12-23 and 24
    settings: earlier
    train: gem-mjx train algo=ALGO task=cartpole-swingup seeds=3 steps=100000 eval_every=10000 save_replay=false checkpoint_every=0
    runs:
      - cartpole-swingup-gem-h100-2026-12-23-3-seeds-100k
      - cartpole-swingup-tdmpc2-h200-2026-12-24-3-seeds-100k
    also:
      - cartpole-swingup-tdmpc2-h100-2026-12-23-3-seeds-43k
    reference: published_dmc_tdmpc2_returns.json
    finding: >-
      GEM-MPC 865.4 [858.5, 871.8] against our TD-MPC2's 837.7 [789.8, 863.0] (published
      839.5; P(gem > tdmpc2) = 0.78 [0.33, 1.00]): ahead from 40.7k on, behind at 10.9k and
      20.8k, while its policies are narrow and TD-MPC2's prior is wide. A second TD-MPC2
      run on an H100 (the -43k dir) overlaps at 10.9k (313-526 against 477-505).

  - dir: cartpole-swingup-log-std-min-0-21k
    group: cartpole-swingup, 5M model
    title: "`cartpole-swingup`: a log-std floor of 0 for GEM-MPC's policies, to 20.8k"
    card: NVIDIA H200 (gem H100)
    date: 2026-12-24
    settings: earlier
    train: the command above with algo=gem steps=20000 model.log_std_min=0.0
    runs:
      - cartpole-swingup-gem-h100-2026-12-23-3-seeds-100k
      - cartpole-swingup-gem-log-std-min-0-h200-2026-12-24-3-seeds-21k
      - cartpole-swingup-tdmpc2-h200-2026-12-24-3-seeds-100k
    reference: published_dmc_tdmpc2_returns.json
    finding: >-
      The floor closes the early gap (440.8 / 722.8 at 10.9k / 20.8k against TD-MPC2's
      428.7 / 723.4 and gem's 225.9 / 531.4): early on this task the gap is the policies'
      width. The default stays (see the tiny h1hand-stand check of the floor).

  - dir: cartpole-swingup-plan-bf16-check
    group: cartpole-swingup, 5M model
    title: "`cartpole-swingup`: the plan's matmuls in bf16 against float32, to 20.8k"
    card: NVIDIA H200
    date: 2026-12-22
    settings: earlier
    train: gem-mjx train algo=gem task=cartpole-swingup seeds=3 steps=20000 eval_every=10000 save_replay=false checkpoint_every=0 (planner.plan_matmul_dtype=float32 for the baseline)
    runs:
      - cartpole-swingup-gem-h200-2026-12-21-defaults-3-seeds-20k
      - cartpole-swingup-gem-h200-2026-12-22-plan-bf16-3-seeds-20k
    finding: >-
      Within the seed spread (IQM 692 against 739 at 20.8k) with the gates passing what
      float32's pass (0.287 / 0.305 against 0.288 / 0.307): the plan in bf16 is the default.

  - dir: cartpole-swingup-bf16-check
    group: cartpole-swingup, 5M model
    title: "`cartpole-swingup`: every matmul in bf16 with the gates' shared-latent Q, against float32"
    card: NVIDIA H200
    date: 2026-12-21
    settings: earlier
    train: the command above with model.matmul_dtype=bfloat16 gating.shared_latent_q=true
    runs:
      - cartpole-swingup-gem-h200-2026-12-21-defaults-3-seeds-20k
      - cartpole-swingup-gem-h200-2026-12-21-bf16-sharedq-3-seeds-20k
    finding: >-
      Returns level (776 [655, 872] against 739 [695, 813]), but both gates pass 7-9 points
      more targets in bf16: trained networks stay float32, the shared-latent Q is the
      default.

  - dir: cartpole-swingup-envs-check
    group: cartpole-swingup, 5M model
    title: "`cartpole-swingup`: 16 against 64 envs, to 20.8k"
    card: NVIDIA H200
    date: 2026-12-20
    settings: earlier
    train: the command above with num_envs=64 for the second run
    runs:
      - cartpole-swingup-gem-h200-defaults-3-seeds-20k
      - cartpole-swingup-gem-h200-fast-3-seeds-20k
    finding: >-
      64 envs learn more slowly per env step (401 against 716): 16 envs stay the default.

  - dir: h1hand-stand-cpu-tiny-gem-tdmpc2
    group: Tiny model on a 2-core CPU
    title: "`h1hand-stand`, tiny model: every variant, 4 seeds, 8k steps"
    card: 2-core AMD EPYC
    date: 2026-12-22 and 23
    settings: earlier
    train: gem-mjx train preset=cpu algo=ALGO task=h1hand-stand seeds=4 steps=8000 seed_steps=2000 eval_every=8000 eval_episodes=4
    runs:
      - h1hand-stand-tdmpc2-cpu-tiny-4-seeds
      - h1hand-stand-bmpc-cpu-tiny-4-seeds
      - h1hand-stand-pompc-cpu-tiny-4-seeds
      - h1hand-stand-pompc_lr-cpu-tiny-4-seeds
      - h1hand-stand-gem_only_pi_bc-cpu-tiny-4-seeds
      - h1hand-stand-gem_only_pi_s-cpu-tiny-4-seeds
      - h1hand-stand-gem_no_gpd-cpu-tiny-4-seeds
      - h1hand-stand-gem-cpu-tiny-no-reg-gate-4-seeds
      - h1hand-stand-gem-cpu-tiny-gate-stats-kl1
      - h1hand-stand-gem-cpu-tiny-gate-stats-kl1-seeds-2-3
      - h1hand-stand-gem-cpu-tiny-gate-stats-kl10
      - h1hand-stand-gem-cpu-tiny-gate-stats-kl10-seeds-2-3
    finding: >-
      At this scale the variants are close: BMPC 23.6, TD-MPC2 20.7, PO-MPC 17.4 (lazy
      reanalyze 18.1), GEM-MPC 16.8 at lambda = 1 and 22.8 at lambda = 10, its pi_bc branch
      alone 24.3, its pi_s branch alone 19.9, without the gates 20.8. pi_reg's gate passes
      few targets because Q_s spreads over 48-67 gate temperatures at lambda = 1.

  - dir: h1hand-stand-cpu-tiny-lambda
    group: Tiny model on a 2-core CPU
    title: "`h1hand-stand`, tiny model: lambda = 1, 3 and 10, with the soft penalty and Q at the replay's actions"
    card: 2-core CPU
    date: 2026-12-15 to 23
    settings: earlier
    train: gem-mjx train preset=cpu task=h1hand-stand seeds=2 steps=8000 seed_steps=2000 eval_every=8000 eval_episodes=4 kl_coef=K (seed=2 for the -seeds-2-3 dirs)
    runs:
      - h1hand-stand-gem-cpu-tiny-kl1
      - h1hand-stand-gem-cpu-tiny-kl1-seeds-2-3
      - h1hand-stand-gem-cpu-tiny-kl3-4-seeds
      - h1hand-stand-gem-cpu-tiny-kl10
      - h1hand-stand-gem-cpu-tiny-kl10-seeds-2-3
    also:
      - h1hand-stand-gem-cpu-tiny-qdata-kl1
      - h1hand-stand-gem-cpu-tiny-qdata-kl10
      - h1hand-stand-gem-cpu-tiny-soft-penalty-kl1
      - h1hand-stand-gem-cpu-tiny-soft-penalty-kl10
    finding: >-
      The overestimate follows pi_s's distance to pi_reg: at lambda = 1 Q_s reaches 25
      against Q_bc's 10 with pi_s 0.4-0.6 nats per dimension from pi_reg; at lambda = 10
      Q_s sits below Q_bc by the soft penalty, as it should. The soft penalty is lambda
      times `kl/pi_s_reg` to within 20% (the -soft-penalty dirs); Q at the replay's actions
      in the -qdata dirs.

  - dir: cartpole-balance-cpu-tiny-4k
    group: Tiny model on a 2-core CPU
    title: "`cartpole-balance`, tiny model: the CPU learning test's job stopped at 4000 steps, 4 seeds (could the check be shorter?)"
    card: 2-core AMD EPYC
    date: 2026-12-25
    settings: source
    train: gem-mjx train algo=gem preset=cpu task=cartpole-balance seeds=4 num_envs=4 steps=4000 seed_steps=1000 log_every=1000 eval_every=1000 eval_episodes=8 capacity=20000
    runs:
      - cartpole-balance-gem-cpu-tiny-4-seeds-4k
    finding: >-
      At 4000 steps the job scores 436.0 (seeds 470.0, 356.5, 510.3, 407.2; std 67.9), 374.8
      at 3000: too close to a random policy's 327 (64 per episode, 22.6 as the standard error
      of 8 episodes) for a one-seed bar several standard deviations from both, so the suite's
      learning check keeps its 8000 steps (656, std 75, on 8 seeds with the earlier settings). 748 s for 4 seeds
      vmapped.

  - dir: cartpole-balance-cpu-tiny-source-settings
    group: Tiny model on a 2-core CPU
    title: "`cartpole-balance`, tiny model: the CPU learning test's job on the source settings, 8 seeds"
    card: 2-core AMD EPYC
    date: 2026-12-25
    settings: source
    train: gem-mjx train algo=gem preset=cpu task=cartpole-balance seeds=8 num_envs=4 steps=8000 seed_steps=1000 log_every=1000 eval_every=8000 eval_episodes=8 capacity=20000
    runs:
      - cartpole-balance-gem-cpu-tiny-source-settings-8-seeds
    finding: >-
      615.2 at 8000 steps (seeds 473.5, 587.1, 710.6, 696.4, 668.3, 706.8, 324.3, 754.4; std
      147.2) against 656 (std 75) on the earlier settings: one seed stays at a random policy's
      327, and the suite's one-seed bar of 430 sits only 1.3 standard deviations below the
      mean, so the check needs a new design on these settings. 1,484 s for 8 seeds vmapped.

  - dir: cartpole-balance-cpu-tiny-lambda
    group: Tiny model on a 2-core CPU
    title: "`cartpole-balance`, tiny model: lambda = 1, 3 and 10, 8 seeds (the CPU learning test's job)"
    card: 2-core AMD EPYC
    date: 2026-12-20 and 23
    settings: earlier
    train: gem-mjx train algo=gem preset=cpu task=cartpole-balance seeds=8 num_envs=4 steps=8000 seed_steps=1000 log_every=1000 eval_every=2000 eval_episodes=8 capacity=20000 kl_coef=K
    runs:
      - cartpole-balance-gem-cpu-tiny-shared-latent-q-8-seeds
      - cartpole-balance-gem-cpu-tiny-kl3-8-seeds
      - cartpole-balance-gem-cpu-tiny-kl10-8-seeds
    reference: published_dmc_tdmpc2_returns.json
    finding: >-
      lambda = 3 is level with lambda = 1, lambda = 10 loses (P(10 > 1) = 0.14 [0.00,
      0.38]); a random policy scores 327.

  - dir: h1hand-stand-cpu-tiny-log-std-min-0
    group: Tiny model on a 2-core CPU
    title: "`h1hand-stand`, tiny model: a log-std floor of 0, 4 seeds"
    card: 2-core AMD EPYC
    date: 2026-12-24
    settings: earlier
    train: gem-mjx train preset=cpu task=h1hand-stand seeds=4 steps=8000 seed_steps=2000 eval_every=8000 eval_episodes=4 model.log_std_min=0.0 save_replay=false checkpoint_every=0
    runs:
      - h1hand-stand-gem-cpu-tiny-gate-stats-kl1
      - h1hand-stand-gem-cpu-tiny-gate-stats-kl1-seeds-2-3
      - h1hand-stand-gem-cpu-tiny-log-std-min-0-4-seeds
      - h1hand-stand-tdmpc2-cpu-tiny-4-seeds
    finding: >-
      21.1 [17.5, 23.7] against gem's 16.8 and TD-MPC2's 20.7, but Q_bc collapses (about 2
      against 11): pi_bc at the floor samples near-random actions in 61 dimensions. The
      default stays.

  - dir: cartpole-swingup-cpu-tiny-early
    group: Tiny model on a 2-core CPU
    title: "`cartpole-swingup`, tiny model: what closes GEM-MPC's early gap, 6 seeds"
    card: 2-core AMD EPYC
    date: 2026-12-24
    settings: earlier
    train: gem-mjx train preset=cpu algo=ALGO task=cartpole-swingup seeds=3 num_envs=16 steps=12000 seed_steps=2000 eval_every=4000 eval_episodes=4 log_every=1000 save_replay=false checkpoint_every=0 (the override in the dir's name; seed=3 for -seeds-3-5)
    runs:
      - cartpole-swingup-gem-cpu-tiny-3-seeds-13k
      - cartpole-swingup-gem-cpu-tiny-3-seeds-13k-seeds-3-5
      - cartpole-swingup-gem-num-samples-128-cpu-tiny-3-seeds-13k
      - cartpole-swingup-gem-kl-coef-0.3-cpu-tiny-3-seeds-13k
      - cartpole-swingup-gem-log-std-min-m1-cpu-tiny-3-seeds-13k
      - cartpole-swingup-gem-log-std-min-m1-cpu-tiny-3-seeds-13k-seeds-3-5
      - cartpole-swingup-gem-log-std-min-0-cpu-tiny-3-seeds-13k
      - cartpole-swingup-gem-log-std-min-0-cpu-tiny-3-seeds-13k-seeds-3-5
      - cartpole-swingup-gem-pi-s-log-std-min-0-cpu-tiny-3-seeds-13k
      - cartpole-swingup-gem-pi-s-log-std-min-0-cpu-tiny-3-seeds-13k-seeds-3-5
      - cartpole-swingup-tdmpc2-cpu-tiny-3-seeds-13k
      - cartpole-swingup-tdmpc2-cpu-tiny-3-seeds-13k-seeds-3-5
    reference: published_dmc_tdmpc2_returns.json
    finding: >-
      Doubling each branch's candidates, weakening the KL or a floor for pi_s alone do not
      close the early gap to TD-MPC2; a floor for all three policies does.

  - dir: cartpole-swingup-envs-check-cpu
    group: Tiny model on a 2-core CPU
    title: "`cartpole-swingup`, tiny model: 16 against 64 envs, to 20k"
    card: 2-core CPU
    date: 2026-12-20
    settings: earlier
    train: gem-mjx train preset=cpu algo=gem task=cartpole-swingup seeds=3 steps=20000 num_envs=N
    runs:
      - cartpole-swingup-gem-cpu-tiny-16-envs-3-seeds-20k
      - cartpole-swingup-gem-cpu-tiny-64-envs-3-seeds-20k
    finding: >-
      As on the 5M model: 64 envs learn more slowly per env step (416 against 591).

  - dir: h1hand-stand-h200-stable
    group: Before the stability fixes of 2026-12-15
    title: "`h1hand-stand`: GEM-MPC on the code of 2026-12-15, 1 seed, to 62.5k"
    card: NVIDIA H200
    date: 2026-12-15
    settings: before-fixes
    train: gem-mjx train algo=gem task=h1hand-stand seeds=1 steps=100000 eval_every=25000 save_replay=false checkpoint_every=0 (stopped at 62.5k)
    runs:
      - h1hand-stand-gem-h200-stable
    reference: published_h1hand_returns.json
    finding: >-
      No divergence to 62.5k (evaluations 33.8 to 65.1); Q_s overestimates.

  - dir: h1hand-stand-cpu-tiny
    group: Before the stability fixes of 2026-12-15
    title: "`h1hand-stand`, tiny model: gate rates, 3 seeds, 30k steps"
    card: 2-core CPU
    date: 2026-12-13
    settings: before-fixes
    train: gem-mjx train preset=cpu task=h1hand-stand seeds=3 steps=30000 eval_every=10000
    runs:
      - h1hand-stand-gem-cpu-tiny
    reference: published_h1hand_returns.json
    finding: >-
      pi_bc's gate falls from 52% to 23% over 30k steps while pi_reg's rises.

  - dir: cartpole-swingup
    group: Before the stability fixes of 2026-12-15
    title: "`cartpole-swingup`: GEM-MPC and TD-MPC2, 3 seeds, stopped at 37.7k and 61.5k"
    card: NVIDIA H200
    date: 2026-12-13
    settings: before-fixes
    train: gem-mjx train algo=ALGO task=cartpole-swingup seeds=3 steps=100000
    stored: false
    finding: >-
      Both above 800 IQM early (816 at 30.8k, TD-MPC2 841 at 60.5k); the gates fell below
      50% within 6k steps. The run dirs were not kept; the report is the one generated then.
