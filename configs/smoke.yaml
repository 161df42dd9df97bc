# Tiny sizes for CI's end-to-end run: every stage executes, nothing is expected to learn.
profile: smoke
seed: 0
results_dir: results/smoke
job_threads: 1          # tiny jobs, mostly single-threaded start-up: two run at once on 2 cores

data:
  image_size: 128
  splits: {train: 16, test: 4, ood: 4}
  shard_size: 8
policy:
  hidden_size: 64
  num_layers: 2
  num_heads: 2
  num_kv_heads: 1
  intermediate_size: 128
  vision_hidden_size: 32
  vision_depth: 1
  vision_num_heads: 2
  vocab_size: 1024
  max_length: 512
  mimetic_attention: 0.7   # the default's copying inits, on the smoke path too
  previous_token_head: 10.0

base_model:
  autocast: auto          # as the default profile's
  steps: 20
  num_threads: 1
  batch_size: 4
  max_length: 256
  context_rate: 0.15    # the real prompt layout on the smoke path too (its long phase-1 prompt items are dropped)
  probe_items: 4
  tokenizer_corpus_items: 500
  checkpoint_every: 10
  log_every: 5

tools:
  config: configs/tools/default.yaml
  prompt_style: names
  training:             # the smoke path's tool models only have to answer (~3x fewer steps than the trainers' epoch caps)
    depth: {steps: 16}
    pointer: {steps: 24}
  accuracy_scenes: 4    # the classical backends' accuracy on 4 fresh scenes, not 20

phase1_irl:
  autocast: auto          # as the default profile's
  algorithm: grpo
  samples: 8
  batch_size: 4
  learning_rate: 1.0e-5
  epochs: 1
  kl_coef: 1.0e-4
  num_rollouts: 2
  max_prompt_length: 1280  # over the whole rollout (phase 1's first prompt is ~940 tokens), or the step trains on nothing
  max_response_length: 64
  max_turns: 2
  tools: [point1, point2]
  max_steps: 1
  micro_batch_size: 4
  keep_rollouts: 2

traces:
  irl_teacher_samples: 4
  universal_teacher_samples: 12
  mock_robot_samples: 4
  workers: 4

sft:
  autocast: auto          # as the default profile's
  algorithm: sft
  samples: 16
  batch_size: 4
  learning_rate: 1.0e-4
  epochs: 1
  warmup_ratio: 0.1
  lr_scheduler: cosine
  max_prompt_length: 512
  max_response_length: 512
  max_steps: 2

stage2_irl:
  autocast: auto          # as the default profile's
  algorithm: grpo
  samples: 8
  batch_size: 4
  learning_rate: 1.0e-5
  epochs: 1
  kl_coef: 1.0e-4
  num_rollouts: 2
  max_prompt_length: 1280  # over the whole rollout (phase 1's first prompt is ~940 tokens), or the step trains on nothing
  max_response_length: 64
  max_turns: 2
  max_steps: 1
  micro_batch_size: 4
  keep_rollouts: 2
  probe_prompts: 2        # the probe path runs on the smoke DAG too
  probe_rollouts: 1

ablation_irl:             # Tables 13/14 studies: one step each
  autocast: auto          # as the default profile's
  algorithm: grpo
  samples: 8
  batch_size: 2
  learning_rate: 1.0e-5
  epochs: 1
  kl_coef: 1.0e-4
  num_rollouts: 2
  max_prompt_length: 1280  # over the whole rollout (phase 1's first prompt is ~940 tokens), or the step trains on nothing
  max_response_length: 64
  max_turns: 2
  max_steps: 1
  micro_batch_size: 4
  keep_rollouts: 2
  composition_scale: 0.004  # 2-8 records per type of the 16-scene split

eval:
  splits: [test]
  max_samples_per_task: 2
  max_turns: 6            # the scripted teacher needs up to ~6 turns (a trained tiny policy answers sooner)
  max_new_tokens: 32      # the untrained smoke policies write to the cap every turn
  batch_size: 32          # the whole split in one decoding batch

variants: [dirl, tool_free_sft, tool_free_rl, tool_sft, tool_nirl, wo_irl_teacher, wo_universal_teacher,
           wo_stage2_irl, direct_irl, single_tool_irl,   # the same DAG as the default profile
           reward_nndc, reward_nndc_noclip, reward_nndc_nonorm, reward_nndc_format, reward_nndc_noexample,
           reward_nsdh, reward_nsdh_noclip, reward_nsdh_nonorm, reward_nac, reward_nac_noclip, reward_nac_nonorm,
           reward_binary, data_all_v1, data_all_v2, data_all_v3, data_no_grounding]

robot:                      # one task per category, one seed: seconds
  seeds: 1
  tasks: [pick_red_box, rel_left_yellow_can, pp_red_ball_black_bin]
  policies: [scripted_teacher]
  max_turns: 12
