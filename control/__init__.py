"""control: the UVMS's controllers and the grasp mission.

Differential kinematics and tasks, the task-priority QP cascade and its system, the
vehicle's MPC and PID, thruster allocation faults, station keeping, and the grasp
mission (modes, transitions, one pure step, a thin system). See docs/architecture.md.
"""
