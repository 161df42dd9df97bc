#!/usr/bin/env bash
# The VERL route for stage-2 IRL at the paper's scale: VERL's GRPO with multi-turn rollouts, tools served by
# Toolshed through its VERL adapter (spacetools.toolshed.adapters.verl). Our own GRPO loop
# (`spacetools train run --variant dirl`) is the reference implementation; this script is the scale-out path.
#
#   bash src/spacetools/train/launch/verl_grpo.sh results/paper/train/sft/final results/paper/verl_dirl
#
# Needs: `pip install --no-deps verl` + the `verl` extra, a Ray cluster with the tool GPUs (configs/tools/paper.yaml
# places each tool on its own GPU via `resources`), and the verl-format parquet of the training split
# (`spacetools scenes export-verl`-style: prompt, images, reward_model.ground_truth, extra_info).
set -euo pipefail
INIT=${1:?checkpoint to start from (the teaching-SFT final/)}
OUT=${2:?output directory}
TRAIN_PARQUET=${TRAIN_PARQUET:-results/paper/data/train/verl.parquet}
GPUS=${GPUS:-4}                       # policy GPUs; Toolshed uses the others
mkdir -p "$OUT"

# 1. Serve the tools (detached, on the cluster) and export their VERL tool config.
spacetools toolshed serve --config configs/tools/paper.yaml --address "${RAY_ADDRESS:-auto}" --replace --no-block
spacetools toolshed export --config configs/tools/paper.yaml --format verl --identifier-names --output "$OUT/toolshed_verl.yaml"

# 2. VERL GRPO with the paper's Table 6 values (batch 64 x 5 rollouts, lr 1e-6, KL 1e-4, 2 epochs).
python3 -m verl.trainer.main_ppo \
    algorithm.adv_estimator=grpo \
    data.train_files="$TRAIN_PARQUET" data.val_files="$TRAIN_PARQUET" \
    data.train_batch_size=64 data.max_prompt_length=8192 data.max_response_length=8192 \
    actor_rollout_ref.model.path="$INIT" \
    actor_rollout_ref.actor.optim.lr=1e-6 \
    actor_rollout_ref.actor.use_kl_loss=True actor_rollout_ref.actor.kl_loss_coef=1e-4 \
    actor_rollout_ref.actor.kl_loss_type=low_var_kl actor_rollout_ref.actor.entropy_coeff=0 \
    actor_rollout_ref.actor.freeze_vision_tower=True \
    actor_rollout_ref.rollout.name=vllm actor_rollout_ref.rollout.n=5 actor_rollout_ref.rollout.temperature=1.0 \
    actor_rollout_ref.rollout.multi_turn.enable=True \
    actor_rollout_ref.rollout.multi_turn.format=hermes \
    actor_rollout_ref.rollout.multi_turn.max_assistant_turns=10 \
    actor_rollout_ref.rollout.multi_turn.tool_config_path="$OUT/toolshed_verl.yaml" \
    trainer.n_gpus_per_node="$GPUS" trainer.nnodes=1 trainer.total_epochs=2 \
    trainer.default_local_dir="$OUT" trainer.logger='[console]'
