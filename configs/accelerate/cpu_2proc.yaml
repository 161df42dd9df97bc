# Two CPU processes (gloo): the distributed path exercised by tests/train/test_distributed.py.
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_CPU
num_machines: 1
num_processes: 2
mixed_precision: "no"
machine_rank: 0
main_training_function: main
rdzv_backend: static
same_network: true
use_cpu: true
