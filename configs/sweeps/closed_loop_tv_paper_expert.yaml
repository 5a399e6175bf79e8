# Time-varying swapping demonstrated by the paper's expert (data.variant: paper), whose pair term
# -(p_i - p_j)/sqrt(1 + 0.1||p_i - p_j||^2) is the gradient of a pair potential, so a matched
# policy can represent it. The release expert's pair term pushes both robots of a close pair the
# same way (+x, +y), which no potential does. Same recipe as the time-varying default otherwise
# (n = 4 alone, 500 steps), three seeds; asks whether the test-loss growth from n = 4 to 64 is
# the head's or the release expert's:
#
#   lemurs sweep configs/sweeps/closed_loop_tv_paper_expert.yaml
#   lemurs bench closed-loop --sweep sweeps/closed_loop_tv_paper_expert --robots 4 12 64 --trials 10
name: closed_loop_tv_paper_expert
configs: [configs/quickstart.yaml]
runs:
  - {task: time_varying_swapping, backbone: self_attention, seed: 0, overrides: {trainer.max_steps: 500, data.mixed_robots: [], data.variant: paper}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 1, overrides: {trainer.max_steps: 500, data.mixed_robots: [], data.variant: paper}}
  - {task: time_varying_swapping, backbone: self_attention, seed: 2, overrides: {trainer.max_steps: 500, data.mixed_robots: [], data.variant: paper}}
overrides:
  trainer.enable_progress_bar: false
jobs: 2
