# The paper's recipe (Table 6): Qwen2.5-VL-3B-Instruct, real tool checkpoints, GPUs.
profile: paper
seed: 0
results_dir: results/paper

data: {}
policy:
  pretrained: Qwen/Qwen2.5-VL-3B-Instruct   # every variant starts here; no base-model stage

base_model: {}

# GPU layout (one 8-GPU node): the policy trains on 4 GPUs (`accelerate launch --config_file
# configs/accelerate/ddp.yaml ...`, or VERL: src/spacetools/train/launch/verl_grpo.sh); Toolshed's tool actors
# take the other GPUs through the `resources` of configs/tools/paper.yaml (pointers, SAM2, depth, grasps each
# on their own), reached over Ray by every rank's rollouts, so tool memory never competes with training.
tools:
  config: configs/tools/paper.yaml
  call_timeout_s: 300.0
  prompt_style: full          # the paper's instructions and JSON schemas in the <tools> block

rewards:
  point_metric: nndc
  point_clip: true
  format_weight: 0.0        # the paper tried lambda = 0.3 and found no gain

phase1_irl:                 # Direct VQA, pointing tool only
  autocast: bfloat16          # mixed precision: float32 weights and optimiser, bfloat16 products
  algorithm: grpo
  samples: 4000
  batch_size: 64
  learning_rate: 1.0e-6
  epochs: 5
  warmup_ratio: 0.0
  kl_coef: 1.0e-4
  entropy_coef: 0.0
  temperature: 1.0
  num_rollouts: 5
  max_prompt_length: 8192
  max_response_length: 8192
  trainable: llm
  tools: [point1]
  qa_types: [robospatial_configuration, robospatial_compatibility, robospatial_vacant, blink_depth,
             cvbench_2d_relation, cvbench_3d_depth]
  clip_epsilon: 0.2
  micro_batch_size: 4
  generation_batch_size: 64
  save_every: 20

traces:                     # 8k teaching traces, IRL teacher : universal teacher = 1 : 3
  irl_teacher_samples: 2000
  universal_teacher_samples: 6000
  mix_ratio: [1, 3]
  reward_threshold: 1.0
  universal_teacher: anthropic
  api_model: claude-sonnet-4-5
  workers: 32
  mock_robot_samples: 500     # the paper's ~500 mock-robot traces (part of the universal share)
  max_new_tokens: 2048

sft:                        # teaching tool use
  autocast: bfloat16          # mixed precision: float32 weights and optimiser, bfloat16 products
  algorithm: sft
  samples: 8000
  batch_size: 8
  learning_rate: 1.0e-5
  epochs: 2
  warmup_ratio: 0.1
  lr_scheduler: cosine
  max_prompt_length: 8192
  max_response_length: 8192
  trainable: llm
  save_every: 500

stage2_irl:                 # Direct VQA, all tools
  autocast: bfloat16          # mixed precision: float32 weights and optimiser, bfloat16 products
  algorithm: grpo
  samples: 8000
  batch_size: 64
  learning_rate: 1.0e-6
  epochs: 2
  warmup_ratio: 0.0
  kl_coef: 1.0e-4
  entropy_coef: 0.0
  temperature: 1.0
  num_rollouts: 5
  max_prompt_length: 8192
  max_response_length: 8192
  trainable: llm
  clip_epsilon: 0.2
  micro_batch_size: 4
  generation_batch_size: 64
  save_every: 20

ablation_irl:               # Tables 13/14: Tool IRL studies with one pointer (Table 13: 1k vacant-space questions)
  autocast: bfloat16          # mixed precision: float32 weights and optimiser, bfloat16 products
  algorithm: grpo
  samples: 1000
  batch_size: 64
  learning_rate: 1.0e-6
  epochs: 5
  warmup_ratio: 0.0
  kl_coef: 1.0e-4
  entropy_coef: 0.0
  temperature: 1.0
  num_rollouts: 5
  max_prompt_length: 8192
  max_response_length: 8192
  trainable: llm
  clip_epsilon: 0.2
  micro_batch_size: 4
  generation_batch_size: 64
  save_every: 20
  composition_scale: 1.0    # Table 14's counts as they are

eval:
  splits: [test]
  temperature: 0.0
  max_turns: 10
  max_new_tokens: 2048
  batch_size: 64
  benchmarks_dir: data/benchmarks

variants: [dirl, tool_free_sft, tool_free_rl, tool_sft, tool_nirl, wo_irl_teacher, wo_universal_teacher,
           wo_stage2_irl, direct_irl, single_tool_irl,
           reward_nndc, reward_nndc_noclip, reward_nndc_nonorm, reward_nndc_format, reward_nndc_noexample,
           reward_nsdh, reward_nsdh_noclip, reward_nsdh_nonorm, reward_nac, reward_nac_noclip, reward_nac_nonorm,
           reward_binary, data_all_v1, data_all_v2, data_all_v3, data_no_grounding]

robot:                      # Table 3's rows; API rows are skipped (with a warning) where no key is set
  seeds: 5
  policies: [scripted_teacher, "hf:results/paper/train/dirl/final", "openai:gpt-5", "anthropic:claude-sonnet-4-5"]
  max_turns: 16
  max_new_tokens: 2048
