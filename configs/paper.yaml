# The paper's recipe (Table 6): Qwen2.5-VL-3B-Instruct, real tool checkpoints, GPUs.
profile: paper
seed: 0
results_dir: results/paper

data: {}
policy:
  pretrained: Qwen/Qwen2.5-VL-3B-Instruct   # every variant starts here; no base-model stage

base_model: {}

tools:
  config: configs/tools/paper.yaml
  call_timeout_s: 300.0
  prompt_style: full          # the paper's instructions and JSON schemas in the <tools> block

rewards:
  point_metric: nndc
  point_clip: true
  format_weight: 0.0        # the paper tried lambda = 0.3 and found no gain

phase1_irl:                 # Direct VQA, pointing tool only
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

traces:                     # 8k teaching traces, IRL teacher : universal teacher = 1 : 3
  irl_teacher_samples: 2000
  universal_teacher_samples: 6000
  mix_ratio: [1, 3]
  reward_threshold: 1.0
  universal_teacher: anthropic
  api_model: claude-sonnet-4-5
  workers: 32

sft:                        # teaching tool use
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

stage2_irl:                 # Direct VQA, all tools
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

eval:
  splits: [test]
  temperature: 0.0
  max_turns: 10
  max_new_tokens: 2048
  batch_size: 64
  benchmarks_dir: data/benchmarks

variants: [dirl, tool_free_sft, tool_free_rl, tool_sft, tool_nirl]
