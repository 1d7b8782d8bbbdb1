# Six PPO λ models of procedural_traps; each team acts with the one whose critic expects the most
# of its observations, every step (formation_env.agents.policies.EnsemblePolicy).
#   formation-env eval --policy models/procedural_traps_lambda.ensemble.yaml --episodes 100 --seed 1000
# Members: configs/train/procedural_traps_lambda.yaml with seeds 1 (the shipped model), 2 and 3,
# and configs/train/procedural_traps_lambda_memory.yaml (4 observations, 10 steps apart) with
# seeds 1, 2 and 3 (formation-env train --recipe NAME --seed S); each member is its run's
# best_model.zip, kept by training's own checkpoint rule. docs/procedural.md has the numbers.
description: PPO λ ensemble of procedural_traps (3 memoryless seeds, 3 with a 4-frame history)
members:
  - procedural_traps_lambda.zip
  - procedural_traps_lambda_ensemble/lambda_seed2.zip
  - procedural_traps_lambda_ensemble/lambda_seed3.zip
  - procedural_traps_lambda_ensemble/memory_seed1.zip
  - procedural_traps_lambda_ensemble/memory_seed2.zip
  - procedural_traps_lambda_ensemble/memory_seed3.zip
commit: step
