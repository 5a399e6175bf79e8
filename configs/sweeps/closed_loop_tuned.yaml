# The fixed-swapping recipe with its closed-loop tuning stage, as one command per run: the
# quickstart recipe (configs/quickstart.yaml: imitation, 750 steps) followed by tuning.steps: 120
# of lemurs finetune's defaults on the run's best.ckpt (teams of 4, 12 and 64, 8 starts each per
# step, lr 0.002), which writes checkpoints/tuned.ckpt; 3 seeds, then both policies of every run
# tested at n = 4, 12, 64 against the expert and the targets of spec §3.1 (10 trials of 10 s,
# under what the robots execute):
#
#   lemurs sweep configs/sweeps/closed_loop_tuned.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_tuned --robots 4 12 64 --trials 10 --imitation-too
name: closed_loop_tuned
configs: [configs/quickstart.yaml]
grid:
  task: [fixed_swapping]
  backbone: [self_attention]
  seed: [0, 1, 2]
overrides:
  trainer.enable_progress_bar: false
  tuning.steps: 120
jobs: 2
