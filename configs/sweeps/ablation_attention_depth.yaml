# Ablation of the self-attention encoder (spec §3): depth W = 1, 2, 3 attention layers per
# stack (hidden widths [], [8], [8, 8]; the paper uses W = 3) x the J form (the paper's
# gyrator z_i [[0, I], [-I, 0]], or the general skew form Z_ij - Z_ji^T) on fixed swapping,
# three seeds: 3 x 2 x 3 = 18 runs, 3 000 steps each (CPU-sized; drop the step override for
# the paper's 10 000). Run names end in -hiddenfeaturesempty / -hiddenfeatures8 /
# -hiddenfeatures8x8 and -jformgyrator / -jformgeneral.
#
#   lemurs sweep configs/sweeps/ablation_attention_depth.yaml
#   lemurs compare sweeps/ablation_attention_depth        # one curve per depth x J form
name: ablation_attention_depth
configs: [configs/base.yaml]
run_config: configs/experiments/{task}-self_attention.yaml
grid:
  task: [fixed_swapping]
  backbone: [self_attention]
  seed: [0, 1, 2]
  overrides:
    model.backbone_options.hidden_features: [[], [8], [8, 8]]
    model.j_form: [gyrator, general]
overrides:
  tuning.steps: 0            # the paper's studies compare imitation (window losses, training sizes); the fixed-swapping config's tuning stage is left out
  trainer.max_steps: 3000
  trainer.val_check_interval: 100
  trainer.enable_progress_bar: false
  data.batch_size: 100
  data.eval_windows: 100
jobs: 2
