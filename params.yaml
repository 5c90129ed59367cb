# The one source of truth DVC tracks. Override with Hydra syntax, e.g.
#   dvc exp run -S 'train.lr=3e-4'      or      python stages/train.py system=sc4 train.lr=3e-4
# `scale` picks a preset from `scales`; sections read it through interpolations.
scale: quick
seed: 0

systems:
  ids: [sc3, sc4, mr, wd, arm6, ws]
  # obstacle sampling ranges (SI units): centre at horizontal distance rho from the base
  # axis, height z; sphere radius r, box full edges d; mr: base offset p of robot b
  obstacles:
    sc3: {rho: [0.15, 0.55], z: [0.0, 0.6], r: [0.03, 0.10]}
    sc4: {rho: [0.15, 0.55], z: [0.0, 0.6], r: [0.03, 0.10]}
    mr: {p: [0.30, 1.10]}
    wd: {rho: [0.25, 0.60], z: [0.0, 0.6], d: [0.05, 0.25]}
    arm6: {rho: [0.25, 0.60], z: [0.0, 0.6], d: [0.05, 0.25]}
    ws: {rho: [0.25, 0.60], z: [0.0, 0.6], d: [0.05, 0.25]}    # arm6's proxy: the same boxes

systems_stage:
  n_configs: 4
  n_obstacles: 3

# Scale presets: `scale: quick` (default; every system in minutes on 2 cores) or
# `scale: paper` (App. C: 4096 obstacles x 2048 configurations, grid 32).
scales:
  quick:
    generate:
      per_system:
        sc3: {n_obstacles: 2048, n_samples: 128, grid: 32}
        sc4: {n_obstacles: 2048, n_samples: 128, grid: 16}
        # mr's self-collision network learns one robot over its two joints (System.self_groups):
        # a 2-D grid, so a finer one costs little
        mr: {n_obstacles: 512, n_samples: 256, grid: 16,
             self: {n_obstacles: 128, n_samples: 1024, grid: 64}}
        wd: {n_obstacles: 2048, n_samples: 128, grid: 32}
        ws: {n_obstacles: 2048, n_samples: 128, grid: 32}
    train: {max_epochs: 300, max_epochs_self: 1000}  # early stopping (patience 30) usually ends first
    benchmark: {n_worlds: 2, n_queries: 5}
    validate: {n_obstacles: 10, grid: 16}
  paper:
    generate:
      per_system:
        sc3: {n_obstacles: 4096, n_samples: 2048, grid: 32}
        sc4: {n_obstacles: 4096, n_samples: 2048, grid: 32}
        # the paper: 32 base offsets x ~3e5 configurations; the same 8.4 M rows over 512
        # offsets generalise better over p (docs/results-paper.md: margin 0.225 -> 0.071)
        mr: {n_obstacles: 512, n_samples: 16384, grid: 32,
             self: {n_obstacles: 512, n_samples: 2048, grid: 128}}
        wd: {n_obstacles: 4096, n_samples: 2048, grid: 32}
        ws: {n_obstacles: 4096, n_samples: 2048, grid: 32}
    train: {max_epochs: 2000, max_epochs_self: 2000}
    benchmark: {n_worlds: 10, n_queries: 10}
    validate: {n_obstacles: 10, grid: 32}

generate:
  shard_size: 16        # obstacles per Parquet shard (the unit of resumption)
  n_workers: 0          # 0: all cores
  refine: true          # bisection of boundary points between grid cells
  n_iter: 10            # bisection steps (edge length / 1024)
  boundary_fraction: 0.5  # share of each obstacle's configurations drawn near its C-obstacle
                        # boundary (0 = the paper's uniform sampling); the sign still comes
                        # from the checker at the exact configuration
  boundary_noise: 1.0   # std of the offset from the boundary point, in grid cells

train:
  hidden: 128           # obstacle families (paper App. C)
  hidden_self: 32       # self-collision
  lr: 0.001
  batch_size: 4096
  patience: 30          # early stopping: epochs without test-loss improvement
  test_fraction: 0.1    # split by obstacle
  margin_confidence: 0.999
  margin_centres: all   # ball centres of the margin's guarantee: all held-out configurations
                        # (a colliding one's ball is unsafe if its radius is positive: the
                        # planners cannot tell) or free (the paper's statement); see
                        # nscdf.learn.margin.calibrate_margin
  truncate: 1.0         # train on min(sdf, truncate): a truncated SCDF is still a 1-Lipschitz
                        # lower bound of the distance, and the loss stays on the region where
                        # balls and planners need accuracy (planned units, rad)
  overestimate_weight: 4.0  # squared errors where the net over-estimates the distance count
                        # this many times (1 = the paper's plain MSE): a conservative field
                        # needs a smaller safety margin
  overestimate_weight_self: 1.0  # the same for self-collision networks: the paper's MSE. Their
                        # margins stay below the obstacle networks' (the field uses the max),
                        # and the weighted loss biased their zero level set into free space
                        # (mr: precision 82 % -> 95 % with MSE; see docs/results-quick.md)
  features:             # input features of the obstacle networks (nscdf.learn.model): raw
                        # (the paper) or base_yaw (joint 0 relative to the obstacle's bearing;
                        # tried at quick scale, not adopted: see docs/design.md)
    sc3: raw
    sc4: raw
    mr: raw
    wd: raw
    arm6: raw
    ws: raw
  device: ""            # "" = cuda if available, else cpu
  num_threads: 0        # 0 = torch default

benchmark:
  planners: [pbrm, pbrm_star, pbrm_star_shortcut, prm, prm_star]  # pbrm_star_shortcut: PBRM* + checked shortcuts
  checkers: [fcl, fastest]   # OMPL validity checkers: python-fcl and the fastest exact-equivalent one
  field: learned             # PBRM field: learned (the trained nSCDF) or clearance (certified)
  field_margins: max         # learned field: the larger of the obstacle and self networks'
                             # calibrated margins for both (max) or each its own (each: larger
                             # balls near self-collision, no faster; docs/design.md)
  n_balls: 250               # PBRM vertices (paper App. D)
  prm_vertices: 500          # PRM offline roadmap (paper App. D)
  k_neighbors: 10            # online neighbours, all planners
  prm_star_time: 1.0         # PRM* online budget per query (s)
  cluttered_obstacles: 5     # obstacles per world in the cluttered setting
  pbrm:                      # PBRM / PBRM* beyond the paper (nscdf.plan.api.PlannerSettings)
    hybrid: true             # ends inside the margin linked by exact-equivalent checked segments
    hybrid_checker: fastest  # checker of those segments, hybrid edges, RRTs and shortcuts
    hybrid_vertices: 500     # checked radius-0 vertices where the field leaves no ball (0: none)
    hybrid_k: 200            # edges tried per hybrid vertex, nearest first (0: PRM*'s ceil(e (1 + 1/D) ln N))
    hybrid_edge_refine: 4    # offline hybrid edges checked at resolution / this (denser than online checks)
    bridge_time: 0.1         # offline RRT per roadmap component left apart (s; 0: off)
    bridge_components: 8     # at most this many components bridged, largest first
    rrt_time: 0.1            # online RRT from a query end nothing else links (s; 0: off)
    rrt_bridge_time: 0.0     # online RRT from the start into the goal's component (s; 0: off)
    max_repairs: 10          # lazy repairs of a path python-fcl rejects (0: return it as is)
    lazy_links: true         # trace query links only as the search needs them (false: all first)
    hybrid_shortcut: false   # PBRM* shortcuts of its checked (hybrid) path pieces (the corner cuts cover them)
    corner_cuts: 2           # PBRM* passes of checked corner cuts over its whole path (0: off)
    corner_fraction: 0.5     # a cut leaves the corner by this fraction of its longer segment
    corner_min_excess: null  # corners straighter than this (excess / chord) are not tried; null:
                             # the system's (nscdf.plan.api.SYSTEM_DEFAULTS: mr 0.2, others 0.1)
    corner_full: true        # try dropping each corner (its neighbours joined) before cutting it
    corridor_gap: 1.0e-3     # PBRM*'s pulled corridor path certified within this relative gap (else a conic program)
    compiled_query: true     # a query in one compiled call (learned field, fastest checker; false: op by op)
    fold_field: true         # query-time field values through the networks folded over cells (built per world)

validate:
  n_obstacles: ${scales.${scale}.validate.n_obstacles}   # unseen geometry vectors (App. C: 10)
  grid: ${scales.${scale}.validate.grid}                 # grid^D configurations per obstacle
  truth: exact              # exact (python-fcl, the paper's truth) or batched
  n_workers: 0              # 0: all cores
