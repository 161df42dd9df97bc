# DeepSpeed ZeRO-2 (optimiser states and gradients sharded): `pip install -e .[paper]` first.
compute_environment: LOCAL_MACHINE
distributed_type: DEEPSPEED
deepspeed_config:
  zero_stage: 2
  offload_optimizer_device: none
  offload_param_device: none
  gradient_accumulation_steps: 1
  gradient_clipping: 1.0
  zero3_init_flag: false
num_machines: 1
num_processes: 4
mixed_precision: bf16
machine_rank: 0
main_training_function: main
rdzv_backend: static
same_network: true
use_cpu: false
