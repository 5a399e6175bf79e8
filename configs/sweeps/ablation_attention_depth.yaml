# Ablation example: self-attention depth (W = 1, 2, 3) x J form (gyrator, general) on fixed swapping, 3 seeds, 3 000 steps.
#   lemurs sweep configs/sweeps/ablation_attention_depth.yaml && lemurs compare sweeps/ablation_attention_depth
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
  tuning.steps: 0            # the studies compare imitation: no tuning stage
  trainer.max_steps: 3000
  trainer.val_check_interval: 100
  trainer.enable_progress_bar: false
  data.batch_size: 100
  data.eval_windows: 100
jobs: 2
