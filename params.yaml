# The one source of truth DVC tracks. Override with Hydra syntax, e.g.
#   dvc exp run -S 'train.lr=3e-4'      or      python stages/train.py system=sc4 train.lr=3e-4
# `scale` picks a preset from `scales`; sections read it through interpolations.
scale: quick
seed: 0

systems:
  ids: [sc3, sc4, mr, wd, arm6]
  # obstacle sampling ranges (SI units): centre at horizontal distance rho from the base
  # axis, height z; sphere radius r, box full edges d; mr: base offset p of robot b
  obstacles:
    sc3: {rho: [0.15, 0.55], z: [0.0, 0.6], r: [0.03, 0.10]}
    sc4: {rho: [0.15, 0.55], z: [0.0, 0.6], r: [0.03, 0.10]}
    mr: {p: [0.30, 1.10]}
    wd: {rho: [0.25, 0.60], z: [0.0, 0.6], d: [0.05, 0.25]}
    arm6: {rho: [0.25, 0.60], z: [0.0, 0.6], d: [0.05, 0.25]}

systems_stage:
  n_configs: 4
  n_obstacles: 3
