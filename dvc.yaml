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
