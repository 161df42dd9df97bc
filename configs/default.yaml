# The embedded default profile: everything runs on a 2-core CPU with models built inside the workflow.
profile: default
seed: 0
results_dir: results

data:                   # scenes per split and image size (spacetools.benchmarks.config.DataConfig)
  image_size: 128
  splits: {train: 2000, test: 300, ood: 200}
policy:                 # tiny Qwen2.5-VL, ~4.4 M parameters (other sizes: spacetools.policy.PolicyConfig defaults)
  num_kv_heads: 6       # full multi-head attention: more value rank for copying arbitrary tokens (+0.4 M params)
  rope_theta: 10000.0   # finer relative positions for a short-context model
  initializer_range: 0.06  # HF's 0.02 is too small at this width: attention starts flat, copying takes >1k steps
  mimetic_attention: 0.7   # keys start near their queries, outputs near the values' transpose: heads copy from step 0
                           # (copy-only screen, 720 CPU s: names 0.59 / numbers 0.95 against 0.00 / 0.05 plain)
  previous_token_head: 10.0 # one layer-0 head starts on the previous token: with the mimetic heads, an induction
                           # circuit copies multi-token spans in order (copy-only screen, 720 CPU s: random spans
                           # 0.50 against 0.08, loss 0.14 against 0.76)
  max_length: 2048      # brief tools prompt (~340 tokens) + image + ~6 turns of calls and outputs

base_model:             # pre-trained once on a general synthetic corpus; every variant starts from it
  steps: 6000           # an upper bound: the CPU budget ends the run, and the cosine anneals to the budget
  cpu_budget_s: 1800    # 30 min of one core, in CPU seconds of the process (fair on a shared machine)
  num_threads: 1        # measured on Dec 21 (a shared host, up to a third of its time stolen): one thread made 2423 steps
                        # in the budget and 30 min, where two made 1836 in 17 min, and 425 in 7 min today (~60 a
                        # minute against one thread's ~80). The skill phase 1 needs grows late: tool_example 0.43 at
                        # step 2000, 0.83 at 2423 (docs/findings.md)
  batch_size: 32        # items per pool slot (pools of 256 items, sorted by length)
  batch_tokens: 1536    # padded tokens a step: ~30 short items or ~4 tool conversations
  autocast: auto        # bfloat16 products where the CPU has AVX512-BF16/AMX, float32 elsewhere. Measured on Dec 21 at
                        # two seeds, same budget: 1962 and 1988 steps against float32's 1562 and 1600; comparison
                        # 0.83 / 0.77 against 0.69 / 0.69, copy 0.77 / 0.77 against 0.64 / 0.69 (docs/findings.md)
  learning_rate: 2.0e-3
  warmup_steps: 50
  max_length: 896       # a question in the real layout: system prompt (77-572 tokens), image (16), questions;
                        # tool_example with the served pointer's whole responses and overlays (at most ~720), and
                        # tool_error_argument, its retry after a wrong key (median ~680, 96% under 896)
  probe_every: 250
  curriculum_steps: 600 # copying first (measured: in the full mix no word was copied by step 1750; copy-heavy
                        # items alone copy scene names at 0.88 by step 540): every later skill reads spans out of the context
  curriculum_task_weights: {copy_names: 4, copy_span: 2, copy_long: 1, copy_number: 1, compare: 2, compare_yes_no: 1.5}
  context_rate: 0.25    # questions in the real prompt layout (a profile system prompt, an image, up to 4 questions):
  context_turns: 4      # measured on a base without it, names copied 0.90 bare, 0.00 under the tools prompt
  context_from_step: 800   # once the bare skills are there (from step 0 they starved them); with mimetic attention
                           # names copy at ~0.6 by step 750, and the budget ends near step 1300
  served_tool_words: 0.3  # tool_example's made-up names take parts of the served tools' names (point, detect_one)
                          # this often, and as often the served pointers' argument key (obj_name): the base then has
                          # them among its tool words and copies them from phase 1's examples (with its own 20
                          # prefixes only, it wrote one of them: `map1.detect_one`; with its own 8 keys, one of them)
  served_examples: 0.1  # a tenth of tool_example items call the served pointers, on scenes, as phase 1 does
  question_frames: 0.5  # half the corpus's questions framed in longer text, as the benchmarks ask them (two of the
                        # frames the 45-word answer-form instruction of the point tasks): phase 1's first calls on
                        # benchmark questions 0.39 -> 0.98 at one seed; RefSpatial calls that name the object 0-2 -> 21-35
                        # of 40 (docs/findings.md)
  compare_scratchpad: axes  # both axes compared column by column, the asked one picked by copying: a relation's two
                            # coordinates right in 42-48 of 50 against 5-12 with `aligned`. Bases of this recipe
                            # (P0, P1: 1800 CPU s, float32) copy 0.77, compare 0.77 / 0.95, and their phase-1
                            # teachers kept 22 and 11 of 252 greedy, where `aligned` bases kept 0-10
  task_weights: {copy_span: 3, copy_long: 2, copy_number: 2, copy_names: 3, read_coordinate: 1, compare: 3, compare_yes_no: 2,
                 compare_named: 1, sort: 1, extreme: 1, key_value: 1.5, json_read: 1.5, scene_describe: 1,
                 scene_attribute: 1, scene_relation: 1, scene_position: 1, tool_calculator: 0.6, tool_chain: 0.5,
                 tool_define: 0.4, tool_error_expression: 0.25, tool_error_missing_word: 0.25, tool_error_busy: 0.25,
                 tool_example: 3, tool_error_argument: 1}

tools:
  config: configs/tools/default.yaml
  prompt_style: names   # method names only (192 prompt tokens for all tools, 464 with signatures): the tiny policy
                        # learns each tool's arguments from its teaching traces
  training:
    pointer: {steps: 3000}  # both pointers, beside the base (5 and 8.5 min). On the test split (point1 / point2), 300
                            # steps without free space: objects 0.51 / 0.48, free space 0; 3000 with it: 0.69 / 0.80,
                            # free space 0.34 / 0.42 (docs/findings.md)

rewards:
  point_metric: nndc
  point_clip: true
  format_weight: 0.0
  tool_error_penalty: 0.5 # RL only, beyond the paper: minus 0.5 x the share of a rollout's tool calls that failed

phase1_irl:             # teacher IRL with the pointing tools only
  algorithm: grpo
  autocast: auto          # scoring forwards in bfloat16 where the CPU has it (~1.17x); generation stays float32
  samples: 512
  batch_size: 8
  learning_rate: 1.0e-4   # at 2e-5 the KL to the base stayed at 0.01 in 12 steps (the teacher was the base); here 0.07-0.09
  epochs: 1
  kl_coef: 1.0e-4
  temperature: 1.0
  num_rollouts: 4
  max_prompt_length: 1024
  max_response_length: 192   # a pointing turn is ~30-60 tokens; of 2868 turns of a sampled P0 teacher 57 ran past
                             # 128 (two-call turns: median 80, the longest 185); one that never stops costs the rest
  max_turns: 4
  tools: [point1, point2]
  qa_types: [robospatial_configuration, robospatial_compatibility, robospatial_vacant, cvbench_2d_relation,
             refspatial_location, refspatial_placement]
                          # the tasks a 2D point answers or decides; not BLINK or CV-Bench 3D, which ask for depth:
                          # every measured collection kept 0 of their 84 attempts, and RefSpatial location 5-16 of 42
                          # (docs/findings.md)
  skip_degenerate_groups: true
  resample_degenerate_attempts: 1
  max_steps: 12           # ~2-3 min on 2 cores (the CPU budget); samples/epochs decide on GPUs
  save_every: 4
  rewards:                # beyond the paper: a call that ran scores no better than a direct guess while the tiny
    tool_success_bonus: 0.5 # policy cannot read points, so without this RL dropped the calls (0.75 -> 0.03 a rollout in
                            # 12 steps); with it they stayed at 1.0-1.3, 98% of them ran (docs/findings.md)

traces:
  irl_teacher_samples: 250
  universal_teacher_samples: 750
  mix_ratio: [1, 3]
  reward_threshold: 1.0
  universal_teacher: scripted
  workers: 32             # conversations in flight (tool calls of different conversations overlap)
  mock_robot_samples: 60  # the paper collects ~500
  irl_attempts_factor: 4.0  # up to four attempts per wanted IRL-teacher trace (~1.1k attempts at ~2.3 a second)
  irl_temperature: 1.0     # rejection sampling: the teacher samples, the correct samples are kept. Measured on one
                           # phase-1 teacher (docs/findings.md): greedy, one attempt each, kept 22 of 250; sampled,
                           # four each, 66 (it now and then draws the rarer answer, "no", which the balance needs)
  give_up_after_attempts: 32  # a task under 1 kept in 32 attempts gives its share to the others: with it, 99 of
                              # 250 (RoboSpatial vacant and RefSpatial placement, never solved, gave theirs up)
  reassign_unfilled_shares: true  # a task that spends its attempts short of its share leaves the rest to the others:
                              # Dec 25's teacher ("yes" to 75% of yes/no questions, RefSpatial location right 41%)
                              # kept 104 of 250 in 1109 attempts with fixed shares; with this, run afresh, 262 in 1290
                              # (250 of them RefSpatial location): the teaching set keeps 1:3, 250:750 (docs/findings.md)

sft:
  algorithm: sft
  autocast: auto          # bfloat16 products where the CPU has AVX512-BF16/AMX: 1.32-1.43x a teaching-set step,
                          # gradient cosine 0.995 to float32 (benchmarks/bench_precision.py); float32 elsewhere
  samples: 1000
  batch_size: 8
  learning_rate: 1.0e-3   # measured: 1e-3 reaches loss 0.8 in 200 steps where 5e-4 stood at 3.0 after 60
  epochs: 10              # max_steps decides on CPU
  warmup_ratio: 0.05
  lr_scheduler: cosine
  max_prompt_length: 1024
  max_response_length: 1024
  max_steps: 600          # ~5 epochs of the teaching set, ~4 s a step on 2 cores (~40 min). Measured (tool_sft from the
                          # layout base, 88 test rollouts): 200 steps, tool errors 0.54, grounded obj_names 0.47; 600 steps, 0.22 and 0.68
  save_every: 50
  log_every: 2

stage2_irl:             # all tools
  algorithm: grpo
  autocast: auto
  samples: 512
  batch_size: 8
  learning_rate: 5.0e-5   # measured from the 600-step SFT (88 greedy test rollouts, mean value 0.258): lr 1e-4 with
  epochs: 1               # kl 1e-4 and no tool-error penalty fell to 0.189 in 16 steps; this recipe held 0.258 and
  kl_coef: 0.05           # 0.248 (seeds 0, 1): it does no harm, and no gain is measurable at this length
  temperature: 1.0
  num_rollouts: 4
  max_prompt_length: 1024
  max_response_length: 256
  max_turns: 6
  skip_degenerate_groups: true
  resample_degenerate_attempts: 0  # a re-draw doubles the rollouts of a step (the error penalty leaves few degenerate)
  max_steps: 16           # a step is 32 rollouts of up to 6 turns: ~2 min on 2 cores
  save_every: 4
  probe_prompts: 16       # the fixed probe batch (same prompts and sampling noise): before, at step 8 and at the end
  probe_rollouts: 2
  probe_every: 8

ablation_irl:           # Tables 13/14 (reward design, data composition): phase-1-style Tool IRL, ~1-2 min each
  algorithm: grpo
  autocast: auto
  samples: 1000           # Table 13: a 1k subset of the vacant-space questions
  batch_size: 8
  learning_rate: 2.0e-5
  epochs: 1
  kl_coef: 1.0e-4
  temperature: 1.0
  num_rollouts: 4
  max_prompt_length: 1024
  max_response_length: 256
  max_turns: 4
  skip_degenerate_groups: true
  max_steps: 6            # the CPU cap (paper_tables target only; not part of the main job)
  save_every: 3
  composition_scale: 1.0  # Table 14's pools at the paper's counts (0.5k-2k per type; yes/no balanced)

eval:
  splits: [test, ood]
  max_samples_per_task: 25   # 275 records per split (11 tasks): ~1-2 min per model on 2 cores
  temperature: 0.0
  max_turns: 6
  max_new_tokens: 256
  batch_size: 64           # conversations decoded together (tiny policy, short prompts: 1.9k tokens/s at 16, 3.2k at 64)

variants: [dirl, tool_free_sft, tool_free_rl, tool_sft, tool_nirl, wo_irl_teacher, wo_universal_teacher,
           wo_stage2_irl, direct_irl, single_tool_irl,
           reward_nndc, reward_nndc_noclip, reward_nndc_nonorm, reward_nndc_format, reward_nndc_noexample,
           reward_nsdh, reward_nsdh_noclip, reward_nsdh_nonorm, reward_nac, reward_nac_noclip, reward_nac_nonorm,
           reward_binary, data_all_v1, data_all_v2, data_all_v3, data_no_grounding]

robot:                      # the simulated robot study (Table 3): 20 tasks x 3 seeds, ~2-3 min on 2 cores
  seeds: 3
  policies: [scripted_teacher]
  max_turns: 12
