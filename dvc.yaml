stages:
  systems:
    cmd: python stages/systems.py
    deps:
      - stages/systems.py
      - src/nscdf/systems
      - src/nscdf/collision
      - src/nscdf/report/draw.py
      - src/nscdf/report/systems.py
    params:
      - seed
      - systems
      - systems_stage
    outs:
      - results/systems

  generate:
    foreach: &families
      sc3-sphere: {system: sc3, family: sphere}
      sc3-self: {system: sc3, family: self}
      sc4-sphere: {system: sc4, family: sphere}
      sc4-self: {system: sc4, family: self}
      mr-offset: {system: mr, family: offset}
      mr-self: {system: mr, family: self}
      wd-box: {system: wd, family: box}
      wd-self: {system: wd, family: self}
    do:
      cmd: python stages/generate.py system=${item.system} family=${item.family}
      deps:
        - stages/generate.py
        - src/nscdf/scdf
        - src/nscdf/systems
        - src/nscdf/collision
        - src/nscdf/learn/training_stage.py
      params:
        - seed
        - scale
        - scales.quick.generate
        - scales.paper.generate
        - generate
        - systems.obstacles
      outs:
        - data/${item.system}/${item.family}:
            persist: true   # complete shards survive an interrupted run (resumable)

  train:
    foreach: *families
    do:
      cmd: python stages/train.py system=${item.system} family=${item.family}
      deps:
        - stages/train.py
        - src/nscdf/learn
        - data/${item.system}/${item.family}
      params:
        - seed
        - scale
        - scales.quick.train
        - scales.paper.train
        - train
      outs:
        - results/${item.system}/models/${item.family}.safetensors
        - results/${item.system}/models/${item.family}.json
      plots:
        - results/${item.system}/train_${item.family}.json:
            cache: false

  roadmap:
    foreach: &settings
      sc3-paper: {system: sc3, setting: paper}
      sc3-cluttered: {system: sc3, setting: cluttered}
      sc4-paper: {system: sc4, setting: paper}
      sc4-cluttered: {system: sc4, setting: cluttered}
      mr-paper: {system: mr, setting: paper}
      wd-paper: {system: wd, setting: paper}
      wd-cluttered: {system: wd, setting: cluttered}
    do:
      cmd: python stages/roadmap.py system=${item.system} setting=${item.setting}
      deps:
        - stages/roadmap.py
        - src/nscdf/plan
        - src/nscdf/bench/plan_bench.py
        - src/nscdf/bench/worlds.py
        - results/${item.system}/models
      params:
        - seed
        - scale
        - scales.quick.benchmark
        - scales.paper.benchmark
        - benchmark.n_balls
        - benchmark.field
        - benchmark.cluttered_obstacles
      outs:
        - results/${item.system}/roadmaps/${item.setting}

  benchmark:
    foreach: *settings
    do:
      cmd: python stages/benchmark.py system=${item.system} setting=${item.setting}
      deps:
        - stages/benchmark.py
        - src/nscdf/plan
        - src/nscdf/bench
        - src/nscdf/collision
        - results/${item.system}/models
        - results/${item.system}/roadmaps/${item.setting}
      params:
        - seed
        - scale
        - scales.quick.benchmark
        - scales.paper.benchmark
        - benchmark
      outs:
        - results/${item.system}/runs/${item.setting}
      metrics:
        - results/${item.system}/bench_${item.setting}.json:
            cache: false

plots:
  - train_loss:
      template: linear
      x: epoch
      y:
        results/sc3/train_sphere.json: [train_loss, test_loss]
