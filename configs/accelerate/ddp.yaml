# Multi-GPU data parallel (DDP) on one node: `accelerate launch --config_file configs/accelerate/ddp.yaml
#   -m spacetools.cli train run --profile configs/paper.yaml --variant dirl --out results/paper/train/dirl`
# Every rank rolls out its own prompt groups (GRPO) or batches (SFT); gradients are averaged.
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_GPU
num_machines: 1
num_processes: 4          # policy GPUs; Toolshed's tools take the node's other GPUs (configs/tools/paper.yaml)
gpu_ids: 0,1,2,3
mixed_precision: bf16
machine_rank: 0
main_training_function: main
rdzv_backend: static
same_network: true
use_cpu: false
