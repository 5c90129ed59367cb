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
      ws-box: {system: ws, family: box}
      ws-self: {system: ws, family: self}
    do:
      cmd: python stages/generate.py system=${item.system} family=${item.family}
      deps:
        - stages/generate.py
        # the modules generation runs (analytic fields and the SLURM launcher are not among them)
        - src/nscdf/scdf/__init__.py
        - src/nscdf/scdf/dataset.py
        - src/nscdf/scdf/labelling.py
        - src/nscdf/scdf/numerical.py
        - src/nscdf/systems
        - src/nscdf/collision
        - src/nscdf/scdf/generation.py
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
        # the modules training runs (field evaluation code is not among them)
        - src/nscdf/learn/training_stage.py
        - src/nscdf/learn/train.py
        - src/nscdf/learn/model.py
        - src/nscdf/learn/margin.py
        - src/nscdf/scdf/dataset.py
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

  validate:
    foreach: [sc3, sc4, mr, wd, ws]
    do:
      cmd: python stages/validate.py system=${item}
      deps:
        - stages/validate.py
        - src/nscdf/learn
        - src/nscdf/collision
        - src/nscdf/systems
        - src/nscdf/scdf/numerical.py
        - results/${item}/models
      params:
        - seed
        - scale
        - scales.quick.validate
        - scales.paper.validate
        - validate
        - systems.obstacles
      metrics:
        - results/${item}/validation.json:
            cache: false

  validation_table:
    cmd: python stages/validate.py table
    deps:
      - stages/validate.py
      - src/nscdf/report/tables.py
      - results/sc3/validation.json
      - results/sc4/validation.json
      - results/mr/validation.json
      - results/wd/validation.json
      - results/ws/validation.json
    outs:
      - results/tables/validation.md:
          cache: false
      - results/tables/validation.tex:
          cache: false
      - results/tables/validation.csv:
          cache: false

  roadmap:
    foreach: &settings  # models: whose trained field the system plans with (arm6: its proxy ws)
      sc3-paper: {system: sc3, setting: paper, models: sc3}
      sc3-cluttered: {system: sc3, setting: cluttered, models: sc3}
      sc4-paper: {system: sc4, setting: paper, models: sc4}
      sc4-cluttered: {system: sc4, setting: cluttered, models: sc4}
      mr-paper: {system: mr, setting: paper, models: mr}
      wd-paper: {system: wd, setting: paper, models: wd}
      wd-cluttered: {system: wd, setting: cluttered, models: wd}
      arm6-paper: {system: arm6, setting: paper, models: ws}
      arm6-cluttered: {system: arm6, setting: cluttered, models: ws}
    do:
      cmd: python stages/roadmap.py system=${item.system} setting=${item.setting}
      deps:
        - stages/roadmap.py
        - src/nscdf/plan
        - src/nscdf/bench/plan_bench.py
        - src/nscdf/bench/worlds.py
        - src/nscdf/collision
        - src/nscdf/systems
        - src/nscdf/learn/field.py
        - src/nscdf/learn/folded.py
        - src/nscdf/learn/world_field.py
        - src/nscdf/learn/model.py
        - results/${item.models}/models
      params:
        - seed
        - scale
        - scales.quick.benchmark
        - scales.paper.benchmark
        - benchmark.n_balls
        - benchmark.field
        - benchmark.field_margins
        - benchmark.cluttered_obstacles
        - benchmark.pbrm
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
        - src/nscdf/systems
        - src/nscdf/learn/field.py
        - src/nscdf/learn/folded.py
        - src/nscdf/learn/world_field.py
        - src/nscdf/learn/model.py
        - results/${item.models}/models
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

  report:
    cmd: python stages/report.py
    deps:
      - stages/report.py
      - src/nscdf/report/benchmark.py
      - src/nscdf/bench/log.py
      - results/sc3/runs/paper
      - results/sc3/runs/cluttered
      - results/sc4/runs/paper
      - results/sc4/runs/cluttered
      - results/mr/runs/paper
      - results/wd/runs/paper
      - results/wd/runs/cluttered
      - results/arm6/runs/paper
      - results/arm6/runs/cluttered
    outs:
      - results/tables/benchmark_paper.md:
          cache: false
      - results/tables/benchmark_paper.tex:
          cache: false
      - results/tables/benchmark_paper.csv:
          cache: false
      - results/tables/benchmark_cluttered.md:
          cache: false
      - results/tables/benchmark_cluttered.tex:
          cache: false
      - results/tables/benchmark_cluttered.csv:
          cache: false
      - results/figures:
          cache: false

plots:
  - train_loss:
      template: linear
      x: epoch
      y:
        results/sc3/train_sphere.json: [train_loss, test_loss]
