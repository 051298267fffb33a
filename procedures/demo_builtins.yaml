# A procedure of engine built-ins only: it runs on the simulated clock with
# no devices, and shows the language: params with units, a shared subtree,
# loops with bounds, a timeout, a guard decorator and a cleanup that always runs.
procedure: demo_builtins
title: Built-in nodes on the simulated clock
version: 1
include: [common/checkpoints.yaml]
params:
  pause: 250 ms
  sweeps: 3
  target: 5 mm
tree:
  finally:
    do:
      sequence:
        - set: { key: progress, value: 0 mm }
        - checkpoint: { message: setup done }
        - repeat:
            times: $sweeps
            do:
              sequence:
                - wait: { duration: $pause }
                - log: { message: sweep done }
        - guard:
            hazard: H-LOOP-01       # config/hazards.yaml: a step running past its planned extent
            while: { check: { key: progress, at_most: 50 mm } }
            do:
              timeout:
                after: 2 s
                do:
                  retry:
                    times: 3
                    do:
                      sequence:
                        - set: { key: progress, value: $target }
                        - check: { key: progress, at_least: $target }
            on_violation: { log: { message: progress ran away } }
        - checkpoint: { message: target reached, pause: 50 ms }
    cleanup:
      log: { message: cleanup ran }
