# DeepSpeed ZeRO-3 (parameters sharded too): for SFT of larger policies. GRPO generation needs whole
# parameters on each rank; use ZeRO-2/DDP for `train grpo`, or the VERL route (scripts/verl_grpo.sh).
compute_environment: LOCAL_MACHINE
distributed_type: DEEPSPEED
deepspeed_config:
  zero_stage: 3
  offload_optimizer_device: none
  offload_param_device: none
  gradient_accumulation_steps: 1
  gradient_clipping: 1.0
  zero3_init_flag: true
  zero3_save_16bit_model: true
num_machines: 1
num_processes: 4
mixed_precision: bf16
machine_rank: 0
main_training_function: main
rdzv_backend: static
same_network: true
use_cpu: false
