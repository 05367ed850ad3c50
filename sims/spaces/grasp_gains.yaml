# uvms tune grasp --space sims/spaces/grasp_gains.yaml: the task-priority gains and the
# mission's speeds of the two-stage grasp, studied with truth perception for speed
# (validate with the scanner: --validate-set 'perception=!ScannerPerception {}').
# Objective: the median time to grasp; constraints: every trial a success, the worst
# end-effector error at the grasp within 4 mm with the truth (the scanner's estimate adds
# a few mm: the 10 mm goal is for the scanner in the loop).
# The tolerances are not tuned: a study that could loosen position_tolerance_m and
# grasp_patience_s (stop 21) halved the time to grasp by grasping at 15 mm, and with the
# scanner its worst error went from 6.2 to 10.5 mm.
sim: grasp
set:
  - "perception=!TruthPerception {}"
params:
  mission.ee_gain: {low: 0.1, high: 1.5}              # 1/s
  mission.ee_ki: {low: 0.0, high: 0.5}                # 1/s^2
  mission.approach_speed_mps: {low: 0.05, high: 0.25}
  mission.grasp_speed_mps: {low: 0.01, high: 0.08}
  mission.settle_s: {low: 0.2, high: 2.0}
objectives:
  - {metric: time_to_grasp_s.median, direction: minimize}
constraints:
  - {metric: success_rate, min: 1.0}
  - {metric: ee_error_at_grasp_mm.max, max: 4.0}
